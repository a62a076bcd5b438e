"""Tests for the on-disk format of cmdlib.cache: nothing executable, every entry verified.

Values of dataclasses must come from ``cmdlib.*`` modules; the stand-ins below (shaped like
the package's results: a MAS, a section, a sweep row) are registered for each test as the
module ``cmdlib._cache_test_types``.  (No ``from __future__ import annotations``: the
dataclass decorator would look the annotations up in that module before it is registered.)
"""

import dataclasses
import enum
import errno
import hashlib
import io
import json
import logging
import math
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
import threading
import types
from pathlib import Path

import numpy as np
import pytest

from cmdlib import cache

FIXTURE = "cmdlib._cache_test_types"
MAGIC = b"cmdlib-cache\n"
POST_INIT_CALLS: list = []


class Color(enum.Enum):
    __module__ = FIXTURE
    RED = 1
    BLUE = "blue"


@dataclasses.dataclass(frozen=True, eq=False)
class FakeMAS:
    """Shaped like cmdlib's MASResult: arrays, ints, a bool, floats."""

    __module__ = FIXTURE
    F: np.ndarray
    t: np.ndarray
    step: np.ndarray
    row: np.ndarray
    determinedness: int
    converged: bool
    eps: float
    build_time_s: float


@dataclasses.dataclass(frozen=True)
class Spec:
    """Frozen, validated in __post_init__, with an init=False field (like the section specs)."""

    __module__ = FIXTURE
    axes: tuple = ("v_y", "theta_p")
    tol: float = 1e-4
    label: str = dataclasses.field(init=False, default="")

    def __post_init__(self):
        POST_INIT_CALLS.append(self.axes)
        object.__setattr__(self, "label", "-".join(self.axes))


@dataclasses.dataclass(frozen=True, eq=False)
class Result:
    """Nested dataclasses, optional values, a dict (like SectionResult / NiRun)."""

    __module__ = FIXTURE
    spec: Spec
    mas: FakeMAS
    covers: bool | None
    coverage: float
    peak: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class Mutable:
    __module__ = FIXTURE
    x: list


@dataclasses.dataclass(frozen=True, slots=True)
class Slotted:
    __module__ = FIXTURE
    a: int
    b: np.ndarray


@dataclasses.dataclass(frozen=True)
class NotInCmdlib:
    a: int = 1


@pytest.fixture(autouse=True)
def fixture_module(monkeypatch):
    module = types.ModuleType(FIXTURE)
    for cls in (Color, FakeMAS, Spec, Result, Mutable, Slotted):
        setattr(module, cls.__name__, cls)
    monkeypatch.setitem(sys.modules, FIXTURE, module)
    return module


def fake_mas(seed: int = 0, m: int = 12, nz: int = 6) -> FakeMAS:
    rng = np.random.default_rng(seed)
    F = np.asfortranarray(rng.normal(size=(m, nz)))
    t = rng.uniform(0.5, 1.5, size=m)
    t.flags.writeable = False
    return FakeMAS(F=F, t=t, step=np.arange(m) // 3, row=rng.integers(0, 8, size=m), determinedness=m // 3,
                   converged=True, eps=1e-3, build_time_s=float(rng.uniform()))


def same(a, b, where="value"):
    """Exact equality: types at every level, float bits, array dtype/shape/order/flags/bytes."""
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, np.ndarray):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        assert a.flags.writeable == b.flags.writeable, f"{where}: writeable flag"
        assert a.flags.f_contiguous == b.flags.f_contiguous and a.flags.c_contiguous == b.flags.c_contiguous, where
        assert a.tobytes() == b.tobytes(), where
    elif isinstance(a, np.generic):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), where
    elif isinstance(a, (float, complex)):
        assert repr(a) == repr(b), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys or their order"
        for k in a:
            same(a[k], b[k], f"{where}[{k!r}]")
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    else:
        assert a == b, where


def entry_path(root: Path, namespace: str, settings) -> Path:
    return root / namespace / f"{cache.cache_key(namespace, settings)}.cache"


def split(path: Path) -> tuple[dict, bytes]:
    """(entry, payload) of a cache file, read as the module docstring describes it."""
    data = path.read_bytes()
    assert data.startswith(MAGIC)
    digest, line, payload = data[len(MAGIC):].split(b"\n", 2)
    assert hashlib.sha256(line).hexdigest().encode() == digest
    return json.loads(line), payload


def forge(path: Path, entry: dict, payload: bytes) -> None:
    """Write a consistent entry (valid checksums) by hand, as an attacker could."""
    entry = {**entry, "payload_bytes": len(payload), "payload_sha256": hashlib.sha256(payload).hexdigest()}
    line = json.dumps(entry, sort_keys=True, separators=(",", ":")).encode()
    path.write_bytes(MAGIC + hashlib.sha256(line).hexdigest().encode() + b"\n" + line + b"\n" + payload)


def warnings_of(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "cmdlib.cache" and r.levelno == logging.WARNING]


# ---------------------------------------------------------------------------
# codec
# ---------------------------------------------------------------------------
def nested_value():
    shared = np.arange(5.0)
    return {
        "result": Result(spec=Spec(("x", "y"), 1e-6), mas=fake_mas(), covers=None, coverage=math.nan,
                         peak={"theta_p": 0.2, "v_y": -0.0}),
        "floats": (math.inf, -math.inf, math.nan, -0.0, 5e-324, 0.1, 1e300, 1.0),
        "ints": [0, -1, 2**100, True, False, None],
        "text": "a\n\"b\" \u00e9 \U0001f600",
        "numpy": (np.float32(1.5), np.float64(0.1), np.int8(-3), np.uint64(2**64 - 1), np.bool_(True),
                  np.longdouble(1) / 3, np.complex64(1 - 2j), np.str_("ab"), np.float64(math.nan)),
        "complex": complex(1.5, -math.inf),
        "containers": [(), [], {}, ((1,), [2.0]), {"z": 1, "a": 2}],
        "enum": (Color.BLUE, Color.RED),
        "arrays": (np.zeros((0, 3)), np.array(["ok", "fail"]), np.array([True, False]), np.array(7, dtype=np.int16),
                   np.arange(6, dtype=">i4").reshape(2, 3), np.array([1 + 2j, math.nan], dtype=np.complex128)),
        "shared": (shared, shared),
        "mutable": Mutable([1, 2]),
        "slotted": Slotted(3, np.ones(2)),
    }


def test_codec_round_trips_nested_values_exactly(tmp_path):
    value = nested_value()
    out = cache.cached("codec", 1, lambda: value, root=tmp_path)
    assert out is value
    calls_before = len(POST_INIT_CALLS)
    back = cache.cached("codec", 1, lambda: pytest.fail("recomputed"), root=tmp_path)
    same(value, back)
    assert back["shared"][0] is back["shared"][1]  # one array object stays one object
    assert back["result"].spec.label == "x-y"  # the init=False field is restored ...
    assert len(POST_INIT_CALLS) == calls_before  # ... without running __post_init__
    with pytest.raises(dataclasses.FrozenInstanceError):
        back["result"].coverage = 1.0
    with pytest.raises(ValueError, match="read-only"):
        back["result"].mas.t[0] = 0.0  # read-only arrays stay read-only
    back["result"].mas.F[0, 0] = 1.0  # writeable ones stay writeable


def test_codec_structure_is_explicit_json(tmp_path):
    structure, arrays = cache.encode_value({"m": fake_mas(), "t": (1, math.inf)})
    text = json.dumps(structure, allow_nan=False)  # strict JSON: no NaN/Infinity literals
    assert '"class": "cmdlib._cache_test_types:FakeMAS"' in text
    assert sorted(arrays) == ["a0", "a1", "a2", "a3"]
    same(cache.decode_value(json.loads(text), arrays), {"m": fake_mas(), "t": (1, math.inf)})


class Point(tuple):
    pass


@pytest.mark.parametrize(
    "value, message",
    [
        ({1, 2}, "builtins.set"),
        (lambda: 0, "builtins.function"),
        ({"a": [1, np.array([None, 1])]}, r"value\['a'\]\[1\].*dtype object"),
        ({1: 2}, "keys must be str"),
        (b"bytes", "builtins.bytes"),
        (Point((1, 2)), "Point"),
        (np.ma.masked_array([1.0]), "MaskedArray"),
        (NotInCmdlib(), r"NotInCmdlib is not a class defined at module level in a cmdlib module"),
        (FakeMAS(*([object()] * 8)), r"value\.F: a value of type builtins\.object"),
        (io.BytesIO(), "_io.BytesIO"),
    ],
)
def test_values_the_codec_cannot_encode_raise_type_error(tmp_path, value, message):
    with pytest.raises(TypeError, match=message):
        cache.cached("refused", 1, lambda: value, root=tmp_path)
    assert not (tmp_path / "refused").exists() or not any((tmp_path / "refused").iterdir())


def test_dataclass_with_attributes_outside_its_fields_is_refused(tmp_path):
    m = Mutable([1])
    m.extra = 2
    with pytest.raises(TypeError, match=r"attributes \['extra'\]"):
        cache.encode_value(m)


def test_decoder_refuses_classes_outside_cmdlib(tmp_path, monkeypatch, fixture_module):
    marker = tmp_path / "imported"
    (tmp_path / "evil_cache_module.py").write_text(
        f"open({str(marker)!r}, 'w').close()\nimport dataclasses\n"
        "@dataclasses.dataclass\nclass Thing:\n    a: int = 0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    fixture_module.Imported = NotInCmdlib  # a dataclass imported into a cmdlib module is not defined there
    bad_classes = [f"{FIXTURE}:Imported", "evil_cache_module:Thing", "os:system", "builtins:object", "cmdlib.report:Path",
                   f"{FIXTURE}:Color", f"{FIXTURE}:FakeMAS.<locals>", "cmdlib:x", "cmdlib._no_such_module:X",
                   f"{FIXTURE}:Mutable.__init__", "cmdlib..x:A"]
    for name in bad_classes:
        with pytest.raises(ValueError, match="cannot decode"):
            cache.decode_value({"dataclass": {"class": name, "fields": {"a": 0}}}, {})
    with pytest.raises(ValueError, match="cannot decode"):
        cache.decode_value({"enum": {"class": "evil_cache_module:Thing", "name": "a"}}, {})
    with pytest.raises(ValueError, match="cannot decode"):
        cache.decode_value({"enum": {"class": f"{FIXTURE}:Color", "name": "GREEN"}}, {})
    # stored fields must be the class's fields
    with pytest.raises(ValueError, match="fields"):
        cache.decode_value({"dataclass": {"class": f"{FIXTURE}:Mutable", "fields": {"x": [], "y": 1}}}, {})
    assert not marker.exists() and "evil_cache_module" not in sys.modules


def test_decoder_checks_arrays_and_tags_against_the_structure():
    arrays = {"a0": np.zeros((2, 3))}
    good = {"ref": "a0", "dtype": "<f8", "shape": [2, 3], "writeable": True}
    same(cache.decode_value({"ndarray": good}, arrays), np.zeros((2, 3)))
    for bad in ({**good, "shape": [3, 2]}, {**good, "dtype": "<f4"}, {**good, "ref": "a1"}):
        with pytest.raises(ValueError, match="cannot decode"):
            cache.decode_value({"ndarray": bad}, arrays)
    for node in ({"scalar": good}, {"float": "1.5"}, {"tuple": [], "extra": 1}, {"set": [1]},
                 {"dict": [["a", 1], ["a", 2]]}, {"dict": [[1, 2]]}, {"complex": [1.0]}):
        with pytest.raises(ValueError, match="cannot decode"):
            cache.decode_value(node, arrays)


# ---------------------------------------------------------------------------
# nothing executable is loaded
# ---------------------------------------------------------------------------
class _Payload:
    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_pickle_payloads_never_run(tmp_path, caplog):
    proof = tmp_path / "proof"
    pickle.loads(pickle.dumps(_Payload(proof)))
    assert proof.exists(), "the payload must work, or this test proves nothing"

    marker = tmp_path / "pwned"
    evil = pickle.dumps(_Payload(marker))
    key = cache.cache_key("evil", 1)
    directory = tmp_path / "evil"
    directory.mkdir()
    for name in (f"{key}.pkl", f"{key}.npz", f"{key}.json"):
        (directory / name).write_bytes(evil)
    assert cache.cached("evil", 1, lambda: 42, root=tmp_path) == 42
    assert not marker.exists()

    # an entry with valid checksums whose payload holds a pickled object array
    entry, _ = split(directory / f"{key}.cache")
    buffer = io.BytesIO()
    np.savez(buffer, a0=np.array([_Payload(marker)], dtype=object))
    forge(directory / f"{key}.cache", {**entry, "value": {"ndarray": {"ref": "a0", "dtype": "|O", "shape": [1],
                                                                      "writeable": True}}}, buffer.getvalue())
    # and the raw pickle as the entry file itself
    with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
        assert cache.cached("evil", 1, lambda: 43, root=tmp_path) == 43
        (directory / f"{key}.cache").write_bytes(evil)
        assert cache.cached("evil", 1, lambda: 44, root=tmp_path) == 44
    assert len(warnings_of(caplog)) == 2
    assert not marker.exists()
    assert cache.cached("evil", 1, lambda: pytest.fail("recomputed"), root=tmp_path) == 44


# ---------------------------------------------------------------------------
# every entry is verified
# ---------------------------------------------------------------------------
def test_bit_flips_anywhere_are_detected(tmp_path, caplog):
    settings = {"n_c": 4}
    path = entry_path(tmp_path, "mas", settings)
    cache.cached("mas", settings, lambda: fake_mas(1), root=tmp_path)
    original = path.read_bytes()
    entry, payload = split(path)
    start_of_payload = len(original) - len(payload)
    rng = np.random.default_rng(7)
    # every byte of the magic, checksum and entry lines, and a sample of the payload (all of F's data)
    positions = list(range(start_of_payload)) + sorted(rng.choice(np.arange(start_of_payload, len(original)),
                                                                  size=300, replace=False).tolist())
    fresh = fake_mas(1)
    for pos in positions:
        data = bytearray(original)
        data[pos] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(data))
        calls = []
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
            out = cache.cached("mas", settings, lambda: calls.append(1) or fresh, root=tmp_path)
        assert calls == [1], f"flip at byte {pos} of {len(original)} was not detected"
        assert out is fresh
        messages = warnings_of(caplog)
        assert len(messages) == 1 and "\n" not in messages[0] and str(path) in messages[0]
    # the last recomputation overwrote the entry: a valid entry again
    same(cache.cached("mas", settings, lambda: pytest.fail("recomputed"), root=tmp_path), fresh)


def test_same_shape_substitution_is_detected(tmp_path, caplog):
    a, b = {"n_c": 4}, {"n_c": 5}
    cache.cached("mas", a, lambda: fake_mas(1), root=tmp_path)
    cache.cached("mas", b, lambda: fake_mas(2), root=tmp_path)
    path_a, path_b = entry_path(tmp_path, "mas", a), entry_path(tmp_path, "mas", b)
    entry_a, payload_a = split(path_a)
    entry_b, payload_b = split(path_b)
    assert len(payload_a) == len(payload_b)  # same shapes, same sizes: only the numbers differ

    attacks = {
        "another key's entry copied over": path_b.read_bytes(),
        "another key's payload spliced in": path_a.read_bytes()[: -len(payload_a)] + payload_b,
    }
    for label, data in attacks.items():
        path_a.write_bytes(data)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
            out = cache.cached("mas", a, lambda: fake_mas(1), root=tmp_path)
        same(out, fake_mas(1))
        assert len(warnings_of(caplog)) == 1, label
    # the entry records what it was computed for; a consistent forgery under another key is refused
    for field, value in (("settings", entry_b["settings"]), ("key", entry_b["key"]), ("version", "2"),
                         ("namespace", "other"), ("format", 1)):
        forge(path_a, {**entry_a, field: value}, payload_a)
        calls = []
        cache.cached("mas", a, lambda: calls.append(1) or fake_mas(1), root=tmp_path)
        assert calls == [1], field


def test_another_entrys_payload_is_a_miss_when_the_caller_checks_the_fit(tmp_path, caplog):
    """A's entry line with B's value and payload, checksums recomputed, passes every checksum;
    only the caller knows the shapes A's settings imply: its check makes it a miss."""
    a, b = {"n_z": 6}, {"n_z": 9}
    cache.cached("mas", a, lambda: fake_mas(1, nz=6), root=tmp_path)
    cache.cached("mas", b, lambda: fake_mas(2, nz=9), root=tmp_path)
    path_a = entry_path(tmp_path, "mas", a)
    entry_a, _ = split(path_a)
    entry_b, payload_b = split(entry_path(tmp_path, "mas", b))
    forge(path_a, {**entry_a, "value": entry_b["value"]}, payload_b)

    def fits(mas):
        if mas.F.shape[1] != a["n_z"]:
            raise ValueError(f"F must have {a['n_z']} columns, got {mas.F.shape}")

    loaded = cache.cached("mas", a, lambda: pytest.fail("recomputed"), root=tmp_path)   # unchecked: B's value
    same(loaded, fake_mas(2, nz=9))
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
        out = cache.cached("mas", a, lambda: fake_mas(1, nz=6), root=tmp_path, check=fits)
    same(out, fake_mas(1, nz=6))
    (message,) = warnings_of(caplog)
    assert "does not fit its settings" in message and "F must have 6 columns" in message and "\n" not in message
    # recomputed and overwritten: the entry fits again, and a check is not applied to a computed value
    same(cache.cached("mas", a, lambda: pytest.fail("recomputed"), root=tmp_path, check=fits), fake_mas(1, nz=6))
    assert cache.cached("c", 1, lambda: 5, root=tmp_path, check=lambda v: pytest.fail("checked")) == 5


def test_truncated_files_are_misses(tmp_path, caplog):
    path = entry_path(tmp_path, "trunc", 1)
    cache.cached("trunc", 1, lambda: fake_mas(3), root=tmp_path)
    original = path.read_bytes()
    for length in sorted({0, 1, len(MAGIC), len(MAGIC) + 64, len(MAGIC) + 65, len(original) // 3,
                          len(original) // 2, len(original) - 100, len(original) - 1}):
        path.write_bytes(original[:length])
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
            out = cache.cached("trunc", 1, lambda: fake_mas(3), root=tmp_path)
        same(out, fake_mas(3))
        assert len(warnings_of(caplog)) == 1, length
        assert path.read_bytes() != original[:length]


def test_stray_files_of_the_old_format_are_ignored(tmp_path, caplog):
    key = cache.cache_key("stray", 1)
    directory = tmp_path / "stray"
    directory.mkdir()
    np.savez(directory / f"{key}.npz", x=np.zeros(3))
    (directory / f"{key}.pkl").write_bytes(pickle.dumps({"x": np.ones(3)}))
    with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
        out = cache.cached("stray", 1, lambda: {"x": np.full(3, 2.0)}, root=tmp_path)
        back = cache.cached("stray", 1, lambda: pytest.fail("recomputed"), root=tmp_path)
    assert warnings_of(caplog) == []
    same(back, {"x": np.full(3, 2.0)})
    same(out, back)


# ---------------------------------------------------------------------------
# odd cache directories
# ---------------------------------------------------------------------------
def test_cache_dir_pointing_at_a_file_is_one_named_error(tmp_path, monkeypatch):
    a_file = tmp_path / "a file"
    a_file.write_text("x")
    for env, inside in ((a_file, None), (a_file / "sub" / "dir", a_file)):
        monkeypatch.setenv(cache.CACHE_DIR_ENV, str(env))
        with pytest.raises(cache.CacheDirError) as info:
            cache.cached("ns", 1, lambda: pytest.fail("computed before the error"))
        message = str(info.value)
        assert isinstance(info.value, ValueError) and "\n" not in message
        assert cache.CACHE_DIR_ENV in message and str(env) in message
        assert inside is None or str(inside) in message
        with pytest.raises(cache.CacheDirError):
            cache.clear_cache()
    monkeypatch.delenv(cache.CACHE_DIR_ENV)
    with pytest.raises(cache.CacheDirError, match="cache root"):
        cache.cached("ns", 1, lambda: 0, root=a_file)


def test_unwritable_cache_returns_the_result_with_a_warning(tmp_path, caplog, monkeypatch):
    # a file where the namespace directory should be
    (tmp_path / "blocked").write_text("in the way")
    with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
        assert cache.cached("blocked", 1, lambda: (1, 2.5), root=tmp_path) == (1, 2.5)
        assert cache.cached("blocked", 2, lambda: [3], root=tmp_path) == [3]  # a sweep goes on
    messages = warnings_of(caplog)  # one warning for the directory, not one per result
    assert len(messages) == 1 and "cannot write" in messages[0] and "\n" not in messages[0]

    # disk full while writing
    def full(path, write):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(cache, "atomic_write", full)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
        same(cache.cached("full", 1, lambda: fake_mas(), root=tmp_path), fake_mas())
    assert len(warnings_of(caplog)) == 1 and "No space left" in warnings_of(caplog)[0]


def test_read_only_cache_directory_returns_the_result(tmp_path):
    root = tmp_path / "ro"
    (root / "ns").mkdir(parents=True)
    script = textwrap.dedent(
        """
        import sys
        import numpy as np
        from cmdlib import cache
        out = cache.cached("ns", 1, lambda: {"x": np.arange(3.0)}, root=sys.argv[1])
        print(out["x"].tolist())
        """
    )
    command = [sys.executable, "-c", script, str(root)]
    if os.geteuid() == 0:  # root ignores permissions unless it gives up the capability
        assert shutil.which("setpriv"), "setpriv (util-linux) is needed to test a read-only cache as root"
        command = ["setpriv", "--bounding-set=-dac_override,-dac_read_search,-fowner", *command]
    os.chmod(root / "ns", 0o555)
    try:
        run = subprocess.run(command, capture_output=True, text=True, timeout=120)
    finally:
        os.chmod(root / "ns", 0o755)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[0.0, 1.0, 2.0]"
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "cannot write" in lines[0] and "PermissionError" in lines[0], run.stderr
    assert list((root / "ns").iterdir()) == []


# ---------------------------------------------------------------------------
# concurrency
# ---------------------------------------------------------------------------
def test_readers_racing_a_refreshing_writer_in_threads(tmp_path, caplog):
    values = [fake_mas(seed, m=200, nz=20) for seed in (1, 2)]
    cache.cached("race", "k", lambda: values[0], root=tmp_path)
    stop = threading.Event()
    errors: list = []
    hits = [0]

    def writer():
        try:
            for i in range(60):
                cache.cached("race", "k", lambda: values[i % 2], root=tmp_path, refresh=True)
        except BaseException as exc:  # noqa: BLE001 -- reported by the test
            errors.append(exc)
        finally:
            stop.set()

    def reader():
        try:
            while not stop.is_set():
                out = cache.cached("race", "k", lambda: pytest.fail("a reader missed"), root=tmp_path)
                assert any(np.array_equal(out.F, v.F) and np.array_equal(out.t, v.t) for v in values)
                hits[0] += 1
        except BaseException as exc:  # noqa: BLE001 -- reported by the test
            errors.append(exc)

    with caplog.at_level(logging.WARNING, logger="cmdlib.cache"):
        threads = [threading.Thread(target=writer)] + [threading.Thread(target=reader) for _ in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=300)
    assert errors == []
    assert warnings_of(caplog) == [], "a reader saw a torn entry"
    assert hits[0] > 0
    assert sorted(p.name for p in (tmp_path / "race").iterdir()) == [f"{cache.cache_key('race', 'k')}.cache"]


def test_readers_racing_a_refreshing_writer_in_processes(tmp_path):
    script = textwrap.dedent(
        """
        import sys, time
        import numpy as np
        from cmdlib import cache
        from cmdlib.params import RobotParams
        role, root = sys.argv[1], sys.argv[2]
        values = [(RobotParams(), {"F": np.full((300, 30), float(i)), "i": i}) for i in (1, 2)]
        if role == "writer":
            for i in range(40):
                cache.cached("race", "k", lambda: values[i % 2], root=root, refresh=True)
        else:
            reads, deadline = 0, time.monotonic() + 60
            while reads < 200 and time.monotonic() < deadline:
                out = cache.cached("race", "k", lambda: values[0], root=root)
                i = out[1]["i"]
                assert out[0] == RobotParams() and np.array_equal(out[1]["F"], values[i - 1][1]["F"])
                reads += 1
            print(reads)
        """
    )
    procs = [subprocess.Popen([sys.executable, "-c", script, role, str(tmp_path)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
             for role in ("writer", "reader", "reader")]
    for proc in procs:
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
        assert err.strip() == "", err  # no warning: no reader ever saw a torn or corrupt entry
