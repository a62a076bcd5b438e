r"""Write one controller design as a self-contained C99 directory: :func:`export_controller`.

The directory holds the design's constant data (``cmd_mpc_data.c``, every number written
exactly as a hexadecimal float), the allocation-free step (``cmd_mpc.c``, the same for every
design: it does what :meth:`cmdlib.controller.DualModeMPC.step` does, see ``cmd_mpc.h``), the
C sources of the installed DAQP version with its licence (``daqp/``), a ``Makefile``, a replay
driver (``replay.c``), a README and ``export.json`` (sizes, settings, the design's fingerprint
:func:`cmdlib.controller.qp_fingerprint`, with which :class:`cmdlib.export.CompiledMPC` checks
that a directory belongs to its design).

What the C step needs of the design: ``t``, ``[F_x F_r]`` (the right-hand side of (36)),
``[-K P]`` (the control law (32)), ``F_w`` and ``2 H`` (the QP as DAQP takes it: DAQP factorises
it once, at ``cmd_mpc_init``), the per-row verification tolerances of the Python ``"daqp"``
backend (:attr:`cmdlib.qp.daqp.DAQPWarmSolver.row_tolerance`), ``L_r`` and the slack rows (the
safe action), the torque limit, and optionally a :class:`cmdlib.controller.StartTable` (points,
scale, radius, working sets as bit sets).

DAQP's sources come from the source distribution of the installed ``daqp`` version, fetched once
with ``pip download`` or given as ``daqp_src`` (:func:`daqp_sources`).  Nothing of DAQP is part of cmdlib.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import logging
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib.cache import cache_root, canonical_settings
from cmdlib.controller import INPUT_LIMIT_TOL, ControllerDesign
from cmdlib.controller.blocking import BlockedDesign
from cmdlib.controller.online import IN_MAS_TOL
from cmdlib.controller.start_table import qp_fingerprint
from cmdlib.qp import DAQPSettings, make_qp_solver

__all__ = ["PRECISIONS", "SINGLE_SETTINGS", "SINGLE_ROW_FLOOR", "daqp_version", "daqp_sources",
           "export_controller", "read_manifest"]

logger = logging.getLogger(__name__)

#: Precisions of an export: ``c_float`` is double, or float (DAQP built with DAQP_SINGLE_PRECISION).
PRECISIONS = ("double", "single")
#: DAQP and verification settings of a single-precision export (the double export uses the Python
#: backend's :class:`cmdlib.qp.DAQPSettings`).  float has about 7 digits and the QP's Hessian the
#: condition number of its slack weights (1e-5 .. 1e5), so DAQP's own default primal tolerance,
#: and a duality gap checked to 1e-3 of 1 + |J|.
SINGLE_SETTINGS = DAQPSettings(primal_tol=1e-6, dual_tol=1e-6, verify_gap_rtol=1e-3)
#: Absolute floor (units of b) added to each row tolerance of a single-precision export: float
#: solutions of this QP with many active rows violate rows by more than a floor near float's
#: resolution, which would reject them and apply the safe action instead.
SINGLE_ROW_FLOOR = 1e-4
#: Manifest of an exported directory.
MANIFEST = "export.json"
FORMAT = "cmdlib-export 1"
_C_DIR = Path(__file__).resolve().parent / "c"
_COPIED = ("cmd_mpc.h", "cmd_mpc.c", "replay.c")


def daqp_version() -> str:
    """Version of the installed ``daqp`` Python package (whose C sources an export compiles)."""
    return importlib.metadata.version("daqp")


# --------------------------------------------------------------------------- DAQP's C sources
def _check_tree(root: Path, version: str, where: str) -> Path:
    """``root`` if it is DAQP ``version``'s unpacked source distribution, else ValueError."""
    csrc = root / "csrc"
    if not ((csrc / "src" / "api.c").is_file() and (csrc / "include" / "api.h").is_file()
            and (root / "LICENSE").is_file()):
        raise ValueError(f"{where} {root} holds no DAQP source distribution (csrc/src, csrc/include, LICENSE)")
    info = root / "PKG-INFO"
    found = next((line.split(":", 1)[1].strip() for line in info.read_text().splitlines()
                  if line.startswith("Version:")), None) if info.is_file() else None
    if found != version:
        raise ValueError(f"{where} {root} holds DAQP {found or '(no version)'}, the installed daqp is {version} "
                         f"(the export compiles the solver the Python controller uses)")
    return root


def _unpack(archive: Path, dest: Path, version: str) -> Path:
    """Unpack the C sources, licence and PKG-INFO of DAQP's sdist ``archive`` into ``dest`` (atomic)."""
    top = f"daqp-{version}/"
    wanted = ("csrc/src/", "csrc/include/", "LICENSE", "PKG-INFO")
    tmp = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}."))
    try:
        with tarfile.open(archive, "r:gz") as tar:
            members = [m for m in tar.getmembers() if m.isfile() and m.name.startswith(top)
                       and m.name[len(top):].startswith(wanted)]
            for m in members:
                m.name = m.name[len(top):]
            tar.extractall(tmp, members=members, filter="data")
        _check_tree(tmp, version, "the archive")
        os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest


def _fetch(cache: Path, version: str) -> Path:
    """``pip download`` DAQP ``version``'s source distribution into ``cache``; its path."""
    cache.mkdir(parents=True, exist_ok=True)
    logger.warning("fetching the DAQP %s C sources: pip download --no-binary daqp daqp==%s", version, version)
    cmd = [sys.executable, "-m", "pip", "download", "--no-binary", "daqp", "--no-deps", "--disable-pip-version-check",
           "-q", f"daqp=={version}", "-d", str(cache)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    archive = cache / f"daqp-{version}.tar.gz"
    if proc.returncode or not archive.is_file():
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise ValueError(f"DAQP {version} C sources not found: none in {cache} and pip download failed ({last}); "
                         f"pass --daqp-src DIR (an unpacked daqp-{version}.tar.gz)")
    return archive


def daqp_sources(daqp_src: str | os.PathLike | None = None) -> Path:
    """The unpacked source distribution of the installed DAQP version (``csrc/``, ``LICENSE``).

    ``daqp_src`` is an unpacked ``daqp-VERSION.tar.gz`` or a directory holding that archive;
    without it the sources are taken from (or fetched once into) ``<cache root>/daqp-src``.
    ValueError (one line) if ``daqp_src`` holds no DAQP sources or another version, or none
    are cached and ``pip download`` fails.
    """
    version = daqp_version()
    if daqp_src is not None:
        root = Path(daqp_src)
        archive = root / f"daqp-{version}.tar.gz"
        if archive.is_file() and not (root / "csrc").is_dir():
            dest = root / f"daqp-{version}"
            return _check_tree(dest, version, "--daqp-src") if dest.is_dir() else _unpack(archive, dest, version)
        return _check_tree(root, version, "--daqp-src")
    cache = cache_root() / "daqp-src"
    dest = cache / f"daqp-{version}"
    if dest.is_dir():
        return _check_tree(dest, version, "the cached")
    archive = cache / f"daqp-{version}.tar.gz"
    return _unpack(archive if archive.is_file() else _fetch(cache, version), dest, version)


# --------------------------------------------------------------------------- numbers as C
def _hex(values: np.ndarray, single: bool) -> list[str]:
    """Exact C literals: hexadecimal floats (``0x1.8p+1``), ``f``-suffixed for float."""
    out = []
    for v in (values.astype(np.float32).astype(float) if single else values.astype(float)).ravel().tolist():
        if not np.isfinite(v):
            raise ValueError(f"cannot export a non-finite number ({v})")
        mant, exp = v.hex().split("p")
        mant = mant.rstrip("0").rstrip(".")
        out.append(f"{mant}p{exp}{'f' if single else ''}")
    return out


def _c_array(ctype: str, name: str, size: str, items: list[str], per_line: int = 6) -> str:
    """``const ctype name[size] = {...};`` with ``per_line`` items a line."""
    if not items:
        items = ["0"]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return f"const {ctype} {name}[{size}] = {{\n    " + ",\n    ".join(lines) + "\n};\n"


def _floats(name: str, size: str, values: Any, single: bool) -> str:
    return _c_array("c_float", name, size, _hex(np.asarray(values, dtype=float), single))


def _ints(name: str, size: str, values: Any, ctype: str = "int") -> str:
    return _c_array(ctype, name, size, [str(int(v)) for v in np.asarray(values).ravel()], per_line=16)


# --------------------------------------------------------------------------- the design's data
def _check_design(design: ControllerDesign) -> None:
    """What the exported step assumes of a design (else ValueError, one line)."""
    if isinstance(design, BlockedDesign):
        raise ValueError("design: a move-blocked design is not exported (the C step is DualModeMPC's)")
    if not isinstance(design, ControllerDesign):
        raise ValueError(f"design must be a ControllerDesign, got {type(design).__name__}")
    if not design.mas.converged:
        raise ValueError("design: its MAS did not converge (mas.converged is False); a controller with an "
                         "unconverged terminal set is not exported")
    n_chat = design.layout.model.n_u * design.n_c
    ok = (design.w_c_hat == slice(0, n_chat) and design.w_c_inf.start == n_chat
          and design.w_c_inf.stop == design.w_s.start and design.w_s.stop == design.n_w
          and design.L_r.shape[0] == n_chat)
    if not ok:
        raise ValueError(f"design: decision vector layout {design.w_c_hat}, {design.w_c_inf}, {design.w_s} "
                         f"is not [c_hat; c_inf; slacks]")
    if not (design.F_w != 0).any(axis=1).all():
        raise ValueError("design: F_w has rows that do not depend on w (no c_inf?); the export does not take them")
    if np.any([design.slack_map[:, j].sum() == 0 for j in range(design.n_s)]):
        raise ValueError("design: a slack column softens no row")


def _sizes(design: ControllerDesign, table) -> dict[str, Any]:
    lay = design.layout.model
    n_blocks = design.n_r + 1
    return {"n_state": lay.n_model_states, "n_x": lay.n_x, "n_u": lay.n_u, "n_y": lay.n_y, "n_pose": 3,
            "n_blocks": n_blocks, "n_z": lay.n_x + lay.n_y * n_blocks, "n_w": int(design.n_w),
            "m": int(design.t.shape[0]), "n_s": int(design.n_s), "n_chat": design.w_c_hat.stop,
            "w_c_inf": design.w_c_inf.start, "w_s": design.w_s.start,
            "use_c_inf": bool(design.layout.use_c_inf), "n_t": 0 if table is None else table.n_points}


def _solver_data(design: ControllerDesign, single: bool) -> tuple[DAQPSettings, np.ndarray]:
    """The DAQP settings and per-row verification tolerances of the exported solve."""
    s = SINGLE_SETTINGS if single else DAQPSettings()
    solver = make_qp_solver(design.H, design.F_w, backend="daqp", **{
        f: getattr(s, f) for f in ("primal_tol", "dual_tol", "iter_limit", "eps_prox", "verify_factor",
                                   "verify_gap_rtol")})
    tol = solver.row_tolerance
    return s, tol + SINGLE_ROW_FLOOR if single else tol


#: C macro of each entry of the manifest's "sizes".
_C_NAMES = {"n_state": "NSTATE", "n_x": "NX", "n_u": "NU", "n_y": "NY", "n_pose": "NPOSE", "n_blocks": "NBLK",
            "n_z": "NZ", "n_w": "NW", "m": "M", "n_s": "NS", "n_chat": "NCHAT", "w_c_inf": "W_CINF", "w_s": "W_S",
            "use_c_inf": "USE_CINF", "n_t": "NT"}


def _header(design: ControllerDesign, sizes: dict, settings: DAQPSettings, table, single: bool) -> str:
    """cmd_mpc_data.h: sizes, scalars and the declarations of the data arrays."""
    defs = "".join(f"#define CMD_{_C_NAMES[k]} {int(v)}\n" for k, v in sizes.items())
    scalars = {"CMD_TAU": design.settings.limits.torque, "CMD_IN_MAS_TOL": IN_MAS_TOL,
               "CMD_INPUT_LIMIT_TOL": INPUT_LIMIT_TOL, "CMD_PRIMAL_TOL": settings.primal_tol,
               "CMD_DUAL_TOL": settings.dual_tol, "CMD_EPS_PROX": settings.eps_prox,
               "CMD_GAP_RTOL": settings.verify_gap_rtol}
    if table is not None:
        scalars["CMD_TAB_RADIUS"] = table.radius
    defs += "".join(f"#define {k} ({_hex(np.array([v]), single)[0]})\n" for k, v in scalars.items())
    defs += (f"#define CMD_ITER_LIMIT {int(settings.iter_limit)}\n#define CMD_NRP (CMD_NY * CMD_NBLK)\n"
             f"#define CMD_NT_BYTES {(sizes['m'] + 7) // 8}\n#define CMD_EXPORT_SINGLE {int(single)}\n")
    decl = ["c_float cmd_t[CMD_M]", "c_float cmd_Fz[CMD_M * CMD_NZ]", "c_float cmd_Uz[CMD_NU * CMD_NZ]",
            "c_float cmd_Fw[CMD_M * CMD_NW]",
            "c_float cmd_R[CMD_NW * (CMD_NW + 1) / 2]" if single else "c_float cmd_H2[CMD_NW * CMD_NW]",
            "c_float cmd_row_tol[CMD_M]",
            "c_float cmd_Lr[CMD_NCHAT * CMD_NRP]", "int cmd_slack_ptr[CMD_NS + 1]", "int cmd_slack_rows[]",
            "int cmd_state_index[CMD_NX]", "int cmd_ref_column[CMD_NY]"]
    if table is not None:
        decl += ["c_float cmd_tab_points[CMD_NT * CMD_NZ]", "float cmd_tab_sq[CMD_NT]", "c_float cmd_tab_scale[CMD_NZ]",
                 "int cmd_tab_pose[CMD_NY]", "unsigned char cmd_tab_active[CMD_NT * CMD_NT_BYTES]"]
    ext = "".join(f"extern const {x};\n" for x in decl)
    return ("/* cmd_mpc_data.h: sizes and data of one exported design (written by cmdlib.export; see\n"
            " * cmd_mpc_data.c for the design it belongs to). */\n#ifndef CMD_MPC_DATA_H\n#define CMD_MPC_DATA_H\n"
            f'#include "types.h"\n\n{defs}\n{ext}\n#endif\n')


def _table_arrays(table, single: bool) -> str:
    active = np.packbits(table.active, axis=1, bitorder="little")
    sq = np.einsum("ij,ij->i", table.points, table.points).astype(np.float32)
    return (_floats("cmd_tab_points", "CMD_NT * CMD_NZ", table.points, single)
            + _c_array("float", "cmd_tab_sq", "CMD_NT", _hex(sq, True))
            + _floats("cmd_tab_scale", "CMD_NZ", table.scale, single)
            + _ints("cmd_tab_pose", "CMD_NY", table.pose_states)
            + _ints("cmd_tab_active", "CMD_NT * CMD_NT_BYTES", active, "unsigned char"))


def _hessian(H: np.ndarray, single: bool) -> str:
    """``2 H`` as the Python backend hands it to DAQP; for float its Cholesky factor (packed by rows)."""
    H2 = 2.0 * (0.5 * (H + H.T))                  # cmdlib.qp.base.validate_problem, then DAQPWarmSolver
    if not single:
        return _floats("cmd_H2", "CMD_NW * CMD_NW", H2, single)
    R = np.linalg.cholesky(H2).T
    return _floats("cmd_R", "CMD_NW * (CMD_NW + 1) / 2", R[np.triu_indices(R.shape[0])], single)


def _data(design: ControllerDesign, tol: np.ndarray, table, single: bool, comment: str) -> str:
    """cmd_mpc_data.c: every array the step reads, exactly."""
    d, lay = design, design.layout.model
    H = np.asarray(d.H, dtype=float)
    rows = [np.flatnonzero(d.slack_map[:, j]) for j in range(d.n_s)]
    ptr = np.concatenate([[0], np.cumsum([r.size for r in rows])]).astype(int)
    parts = [f"/*\n{comment} */\n#include \"cmd_mpc_data.h\"\n\n",
             _floats("cmd_t", "CMD_M", d.t, single),
             _floats("cmd_Fz", "CMD_M * CMD_NZ", np.hstack([d.F_x, d.F_r]), single),
             _floats("cmd_Uz", "CMD_NU * CMD_NZ", np.hstack([-d.K, d.P]), single),
             _floats("cmd_Fw", "CMD_M * CMD_NW", d.F_w, single),
             _hessian(H, single),
             _floats("cmd_row_tol", "CMD_M", tol, single),
             _floats("cmd_Lr", "CMD_NCHAT * CMD_NRP", d.L_r, single),
             _ints("cmd_slack_ptr", "CMD_NS + 1", ptr),
             _ints("cmd_slack_rows", "", np.concatenate(rows) if rows else [0]),
             _ints("cmd_state_index", "CMD_NX", lay.state_indices),
             _ints("cmd_ref_column", "CMD_NY", lay.reference_state_indices)]
    if table is not None:
        parts.append(_table_arrays(table, single))
    return "\n".join(parts)


# --------------------------------------------------------------------------- the directory
def _describe(design: ControllerDesign, recipe: dict | None, precision: str, table, fingerprint: str) -> str:
    s = design.settings
    name = "" if recipe is None else f"settings {recipe['settings']!r}, params {recipe['params']!r}, "
    tab = ("no stored working sets" if table is None
           else f"stored working sets: {table.n_points} points, radius {table.radius:.6g} ({table.source or 'table'})")
    return (f" * Exported by cmdlib.export: {name}n_c = {s.n_c}, n_r = {design.n_r}, Ts = {s.Ts} s,\n"
            f" * torque limit {s.limits.torque} N m, {precision} precision, DAQP {daqp_version()}.\n"
            f" * {tab}.\n * Design fingerprint (sha256 of cmdlib.controller.qp_fingerprint): {fingerprint}\n"
            f" * Numbers are hexadecimal floating-point literals: exact.\n")


def _readme(sizes: dict, precision: str, comment: str) -> str:
    text = (_C_DIR / "README.md.in").read_text()
    return (text.replace("@DESCRIPTION@", comment.replace(" * ", "").strip())
            .replace("@PRECISION@", precision)
            .replace("@NSTATE@", str(sizes["n_state"])).replace("@NBLK@", str(sizes["n_blocks"]))
            .replace("@NU@", str(sizes["n_u"])))


def export_controller(design: ControllerDesign, out_dir: str | os.PathLike, *, precision: str = "double",
                      start_table=None, daqp_src: str | os.PathLike | None = None,
                      recipe: dict | None = None) -> Path:
    """Write ``design`` as a self-contained C99 directory (see the module docstring); returns ``out_dir``.

    Parameters
    ----------
    design : ControllerDesign
        A design with a converged MAS, its decision vector ``[c_hat; c_inf; slacks]``.
    out_dir : path-like
        Created; must not exist or be empty.  Everything is written into a temporary
        directory beside it and renamed at the end, so nothing is ever half-written.
    precision : {"double", "single"}
        ``c_float`` of the C code (single: DAQP built with ``DAQP_SINGLE_PRECISION`` and
        :data:`SINGLE_SETTINGS`).
    start_table : StartTable, optional
        Stored working sets to export with the design (checked against it).
    recipe : dict, optional
        How to remake the design (``{"settings", "n_c", "params"}``, as
        :func:`cmdlib.export.named_design` takes them), recorded so that
        :class:`cmdlib.export.CompiledMPC` can rebuild it from the directory alone.

    Raises
    ------
    ValueError
        Unknown precision, ``out_dir`` not empty, a design the step cannot take (its MAS did not
        converge, zero rows of ``F_w``), a start table of another design, or no DAQP sources.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise ValueError(f"out_dir {str(out_dir)!r} exists and is not an empty directory")
    _check_design(design)
    if start_table is not None:
        start_table.check(design)
    src = daqp_sources(daqp_src)
    single = precision == "single"
    settings, tol = _solver_data(design, single)
    sizes = _sizes(design, start_table)
    fp = qp_fingerprint(design)
    digest = hashlib.sha256(np.ascontiguousarray(fp, dtype=float).tobytes()).hexdigest()
    comment = _describe(design, recipe, precision, start_table, digest)
    manifest = {"format": FORMAT, "precision": precision, "daqp_version": daqp_version(), "sizes": sizes,
                "recipe": recipe, "settings": canonical_settings(design.settings),
                "fingerprint_sha256": digest, "fingerprint": fp.tolist(),
                "start_table": None if start_table is None else {
                    "points": start_table.n_points, "radius": start_table.radius, "source": start_table.source},
                "daqp_settings": canonical_settings(settings)}
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}."))
    try:
        (tmp / "cmd_mpc_data.h").write_text(_header(design, sizes, settings, start_table, single))
        (tmp / "cmd_mpc_data.c").write_text(_data(design, tol, start_table, single, comment))
        for name in _COPIED:
            shutil.copyfile(_C_DIR / name, tmp / name)
        (tmp / "Makefile").write_text((_C_DIR / "Makefile.in").read_text().replace(
            "@PRECISION@", "-DDAQP_SINGLE_PRECISION" if single else ""))
        (tmp / "README.md").write_text(_readme(sizes, precision, comment))
        for part in ("src", "include"):
            shutil.copytree(src / "csrc" / part, tmp / "daqp" / part, ignore=shutil.ignore_patterns("CMakeLists.txt"))
        shutil.copyfile(src / "LICENSE", tmp / "daqp" / "LICENSE")
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
        os.chmod(tmp, 0o755)
        if out_dir.exists():
            out_dir.rmdir()
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def read_manifest(out_dir: str | os.PathLike) -> dict:
    """The ``export.json`` of an exported directory (ValueError if it is not one)."""
    path = Path(out_dir) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{str(out_dir)!r} is not an exported controller ({MANIFEST}: {exc})") from None
    if manifest.get("format") != FORMAT:
        raise ValueError(f"{path}: format {manifest.get('format')!r}, expected {FORMAT!r}")
    return manifest
