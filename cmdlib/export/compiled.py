"""The exported controller compiled and in the loop: :class:`CompiledMPC`, the replay driver, the footprint.

:class:`CompiledMPC` builds an exported directory's shared library (``make lib``), loads it with
:mod:`ctypes` (standard library; the C API is five plain functions and one struct, so cffi would
add a dependency and a build step for nothing) and offers ``reset()`` and ``step(x, r_preview)``
returning :class:`cmdlib.controller.StepResult`, so it satisfies the closed loop's
:class:`cmdlib.closedloop.Controller` protocol: ``simulate``, the scenarios and the campaign run
with the C step in place of :class:`cmdlib.controller.DualModeMPC`.

:func:`replay_trace` runs the directory's ``replay`` driver on recorded states and previews: the
C step timed without Python (``clock_gettime`` around each call, the bench's repeats rule).
:func:`footprint` reads the section sizes of the controller linked alone (``make footprint``).
:func:`compiled_controller` exports and builds a design once into the cache
(``<cache root>/export``, keyed by everything the directory is made of) and returns its
controller.
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib.cache import cache_root, source_version
from cmdlib.analysis.campaign import CampaignSettings
from cmdlib.controller import ControllerDesign, StepResult, design_controller, fig5_settings, fig6_settings
from cmdlib.controller.start_table import FINGERPRINT_RTOL, qp_fingerprint
from cmdlib.model import PROTOTYPE_MODEL, REFERENCE_NAMES

from . import writer
from .writer import daqp_version, export_controller, read_manifest

__all__ = ["SETTINGS", "SETTINGS_NAMES", "PARAMS", "STATUS_NAMES", "named_design", "build", "CompiledMPC",
           "ReplayResult", "replay_trace", "footprint", "compiled_controller"]

#: Robot parameters of an export by name (``--params``): Table I, or the authors' prototype.
PARAMS = {"table1": None, "prototype": PROTOTYPE_MODEL}
#: Status codes of ``cmd_mpc_info.status`` (``cmd_mpc.h``) -> cmdlib's normalised status names.
STATUS_NAMES = {0: "optimal", 1: "infeasible", 2: "unbounded", 3: "iteration_limit", 4: "time_limit",
                5: "numerical_error", 6: "verification_failed"}
_BAD_INPUT, _NOT_INITIALISED = -1, -2


#: ``--settings`` names: the paper's settings (as the campaign and its start tables use them), or
#: the settings of Fig. 5 or Fig. 6, each at the chosen horizon.
SETTINGS = {"paper": lambda n_c: CampaignSettings(n_c=n_c).controller_settings(), "fig5": fig5_settings,
            "fig6": fig6_settings}
SETTINGS_NAMES = tuple(SETTINGS)


def named_design(settings: str = "paper", n_c: int = 10, params: str = "table1") -> ControllerDesign:
    """The design an export names: ``settings`` (:data:`SETTINGS_NAMES`) at ``n_c = n_r = n_c`` for
    robot ``params`` (:data:`PARAMS`); ValueError for an unknown name or a bad horizon."""
    if settings not in SETTINGS:
        raise ValueError(f"unknown settings {settings!r}; valid: {', '.join(SETTINGS_NAMES)}")
    if params not in PARAMS:
        raise ValueError(f"unknown params {params!r}; valid: {', '.join(PARAMS)}")
    return design_controller(SETTINGS[settings](n_c), PARAMS[params])


def _tool(name: str, env: str) -> str:
    """The program ``$env`` (or ``name``), or ValueError if it cannot be found."""
    prog = os.environ.get(env) or name
    if shutil.which(prog) is None:
        raise ValueError(f"no {'C compiler' if env == 'CC' else name} found ({prog!r}): install gcc and make "
                         f"(Debian: apt-get install build-essential)")
    return prog


def build(out_dir: str | os.PathLike, target: str = "lib") -> Path:
    """``make target`` in a directory of :func:`cmdlib.export.export_controller`; the path of the product.

    ``target`` ``"lib"``, ``"replay"``, ``"footprint"`` gives ``libcmd_mpc.so``, ``replay``,
    ``footprint.txt``; ``"all"`` the directory.  ValueError without a compiler or make,
    RuntimeError (with the compiler's last line) if the build fails.
    """
    out_dir = Path(out_dir)
    read_manifest(out_dir)
    cmd = [_tool("make", "MAKE"), "-C", str(out_dir), "-j2", target]
    cc = _tool("cc", "CC")
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "CC": cc})
    if proc.returncode:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"building {out_dir} ({' '.join(cmd[3:])}) failed: {last}")
    return out_dir / {"lib": "libcmd_mpc.so", "replay": "replay", "footprint": "footprint.txt", "all": "."}[target]


class _Info(ctypes.Structure):
    """``cmd_mpc_info`` of ``cmd_mpc.h``."""

    _fields_ = [("status", ctypes.c_int), ("daqp_exitflag", ctypes.c_int), ("iterations", ctypes.c_int),
                ("in_mas", ctypes.c_int), ("used_safe_action", ctypes.c_int), ("clipped", ctypes.c_int),
                ("fallback", ctypes.c_int), ("hinted", ctypes.c_int), ("excess", ctypes.c_double),
                ("cost", ctypes.c_double), ("solve_time_s", ctypes.c_double), ("step_time_s", ctypes.c_double)]


class _InfoSingle(ctypes.Structure):
    """``cmd_mpc_info`` of a single-precision build (``excess`` and ``cost`` are float)."""

    _fields_ = [(n, ctypes.c_float if n in ("excess", "cost") else t) for n, t in _Info._fields_]


def _load_private(lib: Path) -> ctypes.CDLL:
    """dlopen a private copy of ``lib``: its static controller state belongs to one Python object."""
    fd, name = tempfile.mkstemp(prefix="cmd_mpc_", suffix=".so")
    try:
        with os.fdopen(fd, "wb") as fh, open(lib, "rb") as src:
            shutil.copyfileobj(src, fh)
        return ctypes.CDLL(name)
    finally:
        os.unlink(name)


class CompiledMPC:
    """The exported C step as a closed-loop controller (same ``reset``/``step`` as :class:`DualModeMPC`).

    ``out_dir`` is a directory of :func:`cmdlib.export.export_controller` (its library is built
    if needed); ``design`` the design it was exported from (checked by its fingerprint), by
    default remade from the directory's recipe (:func:`named_design`).  ValueError for a
    directory that is not an export, a design of another QP, no recipe and no design, or no
    compiler; RuntimeError if the build or ``cmd_mpc_init`` fails.

    Notes
    -----
    ``StepResult.step_time_s`` and ``solve_time_s`` are the C step's own (``clock_gettime``
    inside ``cmd_mpc_step``), without the ctypes call around it.  ``last_info`` holds the C
    step's whole ``cmd_mpc_info`` (with ``fallback``, ``hinted`` and DAQP's exit flag).
    """

    def __init__(self, out_dir: str | os.PathLike, *, design: ControllerDesign | None = None) -> None:
        self.out_dir = Path(out_dir)
        self.manifest = m = read_manifest(self.out_dir)
        if design is None:
            if not m.get("recipe"):
                raise ValueError(f"{self.out_dir} records no recipe for its design: pass design=")
            design = named_design(**m["recipe"])
        mine = qp_fingerprint(design)
        theirs = np.asarray(m["fingerprint"], dtype=float)
        if mine.shape != theirs.shape or not np.allclose(mine, theirs, rtol=FINGERPRINT_RTOL, atol=FINGERPRINT_RTOL):
            raise ValueError(f"design is not the one {self.out_dir} was exported from (their QP data differ)")
        self.design = design
        self.single = m["precision"] == "single"
        self.backend = "c-single" if self.single else "c"
        self._ctype = ctypes.c_float if self.single else ctypes.c_double
        self._dtype = np.float32 if self.single else np.float64
        self._lib = _load_private(build(self.out_dir, "lib"))
        self._bind()
        lay = design.layout.model
        self._sizes = m["sizes"]
        self._columns = np.asarray(lay.reference_state_indices)
        self._Lr0 = np.ascontiguousarray(design.L_r[:lay.n_u])
        self._n_u = lay.n_u
        flag = self._lib.cmd_mpc_init()
        if flag != 0:
            raise RuntimeError(f"cmd_mpc_init of {self.out_dir} returned DAQP flag {flag}")
        self.last_info = None

    def _bind(self) -> None:
        lib, ptr = self._lib, ctypes.POINTER(self._ctype)
        self._Info = _InfoSingle if self.single else _Info
        lib.cmd_mpc_init.restype = ctypes.c_int
        lib.cmd_mpc_reset.restype = None
        lib.cmd_mpc_step.argtypes = [ptr, ptr, ptr, ctypes.POINTER(self._Info)]
        lib.cmd_mpc_step.restype = ctypes.c_int
        lib.cmd_mpc_solution.restype = ptr
        lib.cmd_mpc_size.argtypes = [ctypes.c_int]
        sizes = [lib.cmd_mpc_size(i) for i in range(8)]
        s = self.manifest["sizes"]
        expected = [s["n_state"], s["n_u"], s["n_blocks"], s["n_pose"], s["n_w"], s["m"], s["n_t"], int(self.single)]
        if sizes != expected:
            raise ValueError(f"{self.out_dir}: library sizes {sizes} differ from its export.json {expected}")

    def reset(self) -> None:
        """Forget the previous solution and DAQP's working set (``cmd_mpc_reset``)."""
        self._lib.cmd_mpc_reset()

    def replay_steps(self, X: Any, previews: Any, *, repeats: int, run_length: int | None = None) -> dict:
        """Time the C step on recorded states with the directory's replay driver (no Python in the loop).

        What :func:`cmdlib.analysis.timing.replay` asks of a controller that replays a trace itself:
        the same steps in order, ``repeats`` times from a reset (and every ``run_length`` steps).
        Returns ``step_time`` (repeats, n) s (``solve_time``: the same, the driver times the whole
        step), ``iterations``, ``success``, ``qp_solved`` (n,) and ``u`` (n, n_u), of the first repeat.
        """
        r = replay_trace(self.out_dir, X, previews, repeats=repeats, run_length=run_length)
        return {"step_time": r.step_time, "solve_time": r.step_time, "iterations": r.iterations,
                "success": ~r.used_safe_action, "qp_solved": ~r.in_mas, "u": r.u}

    def _arrays(self, x: Any, r_preview: Any) -> tuple[np.ndarray, np.ndarray]:
        s = self._sizes
        x = np.asarray(x, dtype=float)
        if x.shape != (s["n_state"],):
            raise ValueError(f"x must have shape ({s['n_state']},), got {x.shape}")
        r = np.asarray(r_preview, dtype=float)
        shape = (s["n_blocks"], len(REFERENCE_NAMES))
        if r.shape not in (shape, shape[1:]):
            raise ValueError(f"r_preview must have shape {shape} or ({shape[1]},), got {r.shape}")
        r = np.ascontiguousarray(np.broadcast_to(r, shape), dtype=self._dtype)
        return np.ascontiguousarray(x, dtype=self._dtype), r

    def step(self, x: Any, r_preview: Any) -> StepResult:
        """The C step for state ``x`` and preview ``r_preview`` (as :meth:`DualModeMPC.step`).

        ValueError for a wrong shape, or a non-finite state or preview (the C step returned
        ``CMD_BAD_INPUT`` and its previous torques).
        """
        xs, rs = self._arrays(x, r_preview)
        u = np.empty(self._n_u, dtype=self._dtype)
        info = self._Info()
        ptr = ctypes.POINTER(self._ctype)
        status = self._lib.cmd_mpc_step(xs.ctypes.data_as(ptr), rs.ctypes.data_as(ptr), u.ctypes.data_as(ptr),
                                        ctypes.byref(info))
        self.last_info = info
        if status == _BAD_INPUT:
            raise ValueError("x and r_preview must be finite (the C step returned CMD_BAD_INPUT)")
        if status == _NOT_INITIALISED:
            raise RuntimeError("the C controller is not initialised")
        d = self.design
        w = np.ctypeslib.as_array(self._lib.cmd_mpc_solution(), shape=(d.n_w,)).astype(float)
        w.flags.writeable = False
        c_hat = w[d.w_c_hat]
        r = rs.astype(float)[:, self._columns].ravel()
        name = STATUS_NAMES.get(status, f"status {status}")
        safe = bool(info.used_safe_action)
        return StepResult(
            u=u.astype(float), c_hat=c_hat, c0=c_hat[:self._n_u] + self._Lr0 @ r,
            c_inf=w[d.w_c_inf] if d.layout.use_c_inf else np.zeros(self._n_u), slack=w[d.w_s],
            cost=float(info.cost), status=f"safe-action:{name}" if safe else name, success=not safe,
            iterations=int(info.iterations), solve_time_s=float(info.solve_time_s),
            step_time_s=float(info.step_time_s), in_mas=bool(info.in_mas), used_safe_action=safe,
            excess=float(info.excess))


# --------------------------------------------------------------------------- the replay driver
@dataclass(frozen=True, eq=False)
class ReplayResult:
    """What the replay driver wrote: one row per step, the step times of every repeat."""

    u: np.ndarray              # (N, n_u) N m, first repeat
    status: np.ndarray         # (N,) int, cmd_mpc_info.status
    iterations: np.ndarray     # (N,) int
    in_mas: np.ndarray         # (N,) bool
    used_safe_action: np.ndarray
    clipped: np.ndarray
    fallback: np.ndarray
    hinted: np.ndarray
    excess: np.ndarray         # (N,) N m, before the clip
    cost: np.ndarray           # (N,)
    step_time: np.ndarray      # (repeats, N) s, the whole C step


def replay_trace(out_dir: str | os.PathLike, X: Any, previews: Any, *, repeats: int = 1,
                 run_length: int | None = None) -> ReplayResult:
    """Run the ``replay`` driver of an exported directory (built if needed) on recorded states and previews.

    ``X`` (N, n_state) holds one state per step, ``previews`` (N, n_r + 1, 3) its preview; the
    trace is replayed ``repeats`` times, each from a reset controller (a step's time is then the
    minimum over its repeats: :attr:`ReplayResult.step_time`), and reset also before every
    ``run_length``-th step (default: one run).
    """
    m = read_manifest(out_dir)["sizes"]
    X = np.asarray(X, dtype=float)
    P = np.asarray(previews, dtype=float)
    if X.ndim != 2 or X.shape[1] != m["n_state"] or P.shape != (X.shape[0], m["n_blocks"], m["n_pose"]):
        raise ValueError(f"X must be (N, {m['n_state']}) and previews (N, {m['n_blocks']}, {m['n_pose']}), "
                         f"got {X.shape} and {P.shape}")
    if not (isinstance(repeats, int) and repeats >= 1):
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    if run_length is not None and not (isinstance(run_length, int) and run_length >= 1):
        raise ValueError(f"run_length must be an integer >= 1, got {run_length!r}")
    driver = build(out_dir, "replay")
    with tempfile.TemporaryDirectory(prefix="cmd_replay_") as tmp:
        trace, out = Path(tmp) / "trace.txt", Path(tmp) / "out.txt"
        values = np.hstack([X, P.reshape(X.shape[0], -1)]).tolist()
        trace.write_text(f"cmd-trace 1\n{X.shape[0]} {repeats} {run_length or 0}\n"
                         + "\n".join(" ".join(float(v).hex() for v in row) for row in values) + "\n")
        proc = subprocess.run([str(driver.resolve()), str(trace), str(out)], capture_output=True, text=True)
        if proc.returncode:
            raise RuntimeError(f"replay failed: {proc.stderr.strip()}")
        lines = out.read_text().split("\n")
    rows = [line.split() for line in lines[2:] if line]
    n_u = m["n_u"]
    num = np.array([[float.fromhex(v) for v in r[:n_u]] + [float.fromhex(v) for v in r[n_u + 7:n_u + 9]]
                    for r in rows])
    ints = np.array([[int(v) for v in r[n_u:n_u + 7]] for r in rows], dtype=int)
    times = np.array([[int(v) for v in r[n_u + 9:]] for r in rows], dtype=float).T * 1e-9
    return ReplayResult(u=num[:, :n_u], status=ints[:, 0], iterations=ints[:, 1], in_mas=ints[:, 2] == 1,
                        used_safe_action=ints[:, 3] == 1, clipped=ints[:, 4] == 1, fallback=ints[:, 5] == 1,
                        hinted=ints[:, 6] == 1, excess=num[:, n_u], cost=num[:, n_u + 1], step_time=times)


def footprint(out_dir: str | os.PathLike) -> dict[str, int]:
    """Bytes of the controller linked alone (``make footprint``: ``size -A``, unused sections dropped).

    ``code`` (.text), ``const_data`` (.rodata: the design's data), ``data`` (.data), ``workspace``
    (.bss: DAQP's workspace and the controller's buffers), and ``flash`` (code + const data +
    data) and ``ram`` (data + workspace, stack not counted).
    """
    text = build(out_dir, "footprint").read_text()
    sums = {"code": 0, "const_data": 0, "data": 0, "workspace": 0}
    prefixes = {".text": "code", ".rodata": "const_data", ".data": "data", ".bss": "workspace"}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            for prefix, key in prefixes.items():
                if parts[0] == prefix or parts[0].startswith(prefix + "."):
                    sums[key] += int(parts[1])
    sums["flash"] = sums["code"] + sums["const_data"] + sums["data"]
    sums["ram"] = sums["data"] + sums["workspace"]
    return sums


# --------------------------------------------------------------------------- cached builds
def _build_key(design: ControllerDesign, precision: str, table) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(qp_fingerprint(design)).tobytes())
    h.update(f"{precision} {daqp_version()} {source_version(writer)}".encode())
    for name in sorted(p.name for p in writer._C_DIR.iterdir()):
        h.update((writer._C_DIR / name).read_bytes())
    if table is not None:
        for a in (table.points, table.scale, table.active, table.pose_states, np.array([table.radius])):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


@lru_cache(maxsize=8)
def _built(key: str, design: ControllerDesign, precision: str, table) -> Path:
    root = cache_root() / "export"
    final = root / key
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f".{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)          # another process building the same key: wait, then reuse it
        if not (final / "libcmd_mpc.so").is_file() or not (final / "replay").is_file():
            shutil.rmtree(final, ignore_errors=True)
            tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{key}."))
            try:
                export_controller(design, tmp / "c", precision=precision, start_table=table)
                build(tmp / "c", "all")
                os.replace(tmp / "c", final)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
    return final


def compiled_controller(design: ControllerDesign, *, precision: str = "double", start_table=None) -> CompiledMPC:
    """A :class:`CompiledMPC` of ``design``, exported and built once into ``<cache root>/export``.

    The build directory is keyed by the design's QP data, the precision, the start table, the
    DAQP version and the sources of the export, so a change of any of them builds afresh.  Each
    call returns a new controller (its own copy of the library's state) on the cached build.
    """
    if precision not in writer.PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(writer.PRECISIONS)}, got {precision!r}")
    key = _build_key(design, precision, start_table)
    return CompiledMPC(_built(key, design, precision, start_table), design=design)
