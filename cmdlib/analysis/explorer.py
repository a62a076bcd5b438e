"""The precomputed cases of the book's two explorers, stored as committed data under ``data/explorer/``.

- the **section explorer** (Sections III-D/G/H, Figs 5-6): the MCAS section over (v_y, theta_p) for
  every :class:`SectionCase` of :data:`SECTION_GRID` (n_c, a scale of Q's position weights, a scale
  of R, the settings of Fig 5 or Fig 6, the plane through the origin or through theta_p_dot =
  4 rad/s), computed by :func:`cmdlib.analysis.sections.section_sweep`;
- the **run explorer** (Section IV): the closed loop of every :class:`RunCase` of :data:`RUN_GRID`
  (scenario, n_c, torque limit, model), computed by :func:`compute_run` through
  :func:`cmdlib.analysis.sweep.run_sweep`.

Both sweeps are cached, run on any executor (a process pool, a Dask cluster) and show progress.
:func:`write_explorer_data` stores the results (an npz of the arrays and ``manifest.json`` with the
grids, the summaries, the time taken and the SHA-256 of the npz), :func:`load_explorer_data` reads and
verifies them; the book draws them with :mod:`cmdlib.plots.explorer` and ``tests/test_explorer.py``
recomputes a few cases and requires them equal to the stored ones.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import itertools
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib import closedloop
from cmdlib.analysis.feasibility import figure_settings
from cmdlib.analysis.sections import HATCHED, SectionResult, SectionSpec, section_sweep
from cmdlib.analysis.sweep import run_sweep
from cmdlib.cache import code_version
from cmdlib.controller import paper_settings
from cmdlib.model import PROTOTYPE_MODEL, REFERENCE_NAMES, STATE_NAMES
from cmdlib.report import to_jsonable, write_bytes, write_json

__all__ = ["SECTION_GRID", "RUN_GRID", "PAPER_SECTION", "PAPER_RUN", "EXPLORER_DIR", "SectionCase", "RunCase",
           "StoredSection", "RunRecord", "section_cases", "run_cases", "section_record", "compute_run",
           "compute_explorer_data", "write_explorer_data", "ExplorerData", "load_explorer_data"]

#: The section explorer's grid: every combination is one stored section.
SECTION_GRID = {"n_c": (1, 2, 4, 8, 12, 16, 20, 28), "q_scale": (0.1, 1.0, 10.0), "r_scale": (0.1, 1.0, 10.0),
                "figure": ("fig5", "fig6"), "plane": ("origin", "theta_p_dot")}
#: The run explorer's grid: every combination is one stored closed loop.
RUN_GRID = {"scenario": ("step-y", "step-x", "disturbance-vy", "figure8"), "n_c": (4, 10, 16, 28),
            "torque": (0.05, 0.1, 0.2), "model": ("table1", "prototype")}
#: The paper's own configuration on each grid (the figures' weights; the simulation settings).
PAPER_SECTION = {"q_scale": 1.0, "r_scale": 1.0}
PAPER_RUN = {"n_c": 10, "torque": 0.1, "model": "table1"}
#: Where the committed explorer data live.
EXPLORER_DIR = Path(__file__).resolve().parents[2] / "data" / "explorer"

_MODELS = {"table1": None, "prototype": PROTOTYPE_MODEL}
_PLANES = {"origin": (), "theta_p_dot": HATCHED}
_POSITIONS = ("x", "y", "phi")  # the weights of Q that q_scale multiplies
_NS_RUN = "explorer-run"
_FORMAT = 1
_NPZ = "explorer.npz"
_MANIFEST = "manifest.json"
#: summary entries that are wall-clock measurements (not a function of the case): not stored
_WALL_CLOCK = ("timing", "solve_time_median", "solve_time_max", "step_time_median", "step_time_max",
               "step_time_peak_at", "step_time_max_after_first")


def _check(value: Any, name: str, allowed: tuple) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


@dataclass(frozen=True)
class SectionCase:
    """One combination of :data:`SECTION_GRID`: the figure's settings at ``n_c`` with its position
    weights of Q times ``q_scale`` and R times ``r_scale``, sectioned in ``plane``."""

    n_c: int
    q_scale: float
    r_scale: float
    figure: str
    plane: str

    def __post_init__(self) -> None:
        for name, allowed in SECTION_GRID.items():
            _check(getattr(self, name), name, allowed)

    def spec(self) -> SectionSpec:
        """The section spec of this case (free slacks, as in Figs 5-6)."""
        base = figure_settings(self.figure, self.n_c)
        Q = tuple(q * self.q_scale if name in _POSITIONS else q for name, q in zip(STATE_NAMES, base.Q))
        settings = dataclasses.replace(base, Q=Q, R=np.asarray(base.R) * self.r_scale)
        return SectionSpec(settings, through=_PLANES[self.plane])


@dataclass(frozen=True)
class RunCase:
    """One combination of :data:`RUN_GRID`: a named scenario at horizon ``n_c = n_r`` with the wheel
    torque limit ``torque`` (N m), on the model ``model`` (design and plant)."""

    scenario: str
    n_c: int
    torque: float
    model: str

    def __post_init__(self) -> None:
        for name, allowed in RUN_GRID.items():
            _check(getattr(self, name), name, allowed)

    @property
    def axis(self) -> str:
        """The translation the scenario moves along (x for the x step, else y)."""
        return "x" if self.scenario == "step-x" else "y"

    def settings(self):
        """The simulation settings with this torque limit (the scenario sets the horizon)."""
        base = paper_settings()
        return dataclasses.replace(base, limits=dataclasses.replace(base.limits, torque=self.torque))


def _grid_cases(cls, grid: dict) -> list:
    return [cls(**dict(zip(grid, values))) for values in itertools.product(*grid.values())]


def section_cases() -> list[SectionCase]:
    """Every :class:`SectionCase` of :data:`SECTION_GRID`, the last field varying fastest."""
    return _grid_cases(SectionCase, SECTION_GRID)


def run_cases() -> list[RunCase]:
    """Every :class:`RunCase` of :data:`RUN_GRID`, the last field varying fastest."""
    return _grid_cases(RunCase, RUN_GRID)


@dataclass(frozen=True, eq=False)
class StoredSection:
    """What the section explorer shows of one case: the exact polygon ((k, 2) counter-clockwise, v_y in
    m/s, theta_p in rad), its area, the covered fraction of the expected violation box and whether
    the box is covered, and the size of the design (MAS rows, slacks, QP degrees of freedom)."""

    vertices: np.ndarray
    area: float
    coverage: float
    covers: bool
    mas_rows: int
    n_s: int
    dof: int


def section_record(result: SectionResult) -> StoredSection:
    """The stored part of a :class:`~cmdlib.analysis.sections.SectionResult`."""
    return StoredSection(vertices=np.asarray(result.section.vertices, dtype=float), area=float(result.section.area),
                         coverage=float(result.coverage), covers=bool(result.covers), mas_rows=int(result.mas_rows),
                         n_s=int(result.n_s), dof=int(result.dof))


@dataclass(frozen=True, eq=False)
class RunRecord:
    """What the run explorer shows of one closed loop: the instants (N,), the position along the
    scenario's axis with its reference, theta_p, the velocity along the axis (N,) and the applied
    torques (N, 4); ``summary`` is :meth:`~cmdlib.closedloop.SimulationResult.summary` without its
    wall-clock entries (health, pre-clip excess, tracking and stopping figures)."""

    t: np.ndarray
    position: np.ndarray
    reference: np.ndarray
    theta_p: np.ndarray
    velocity: np.ndarray
    tau: np.ndarray
    summary: dict


def compute_run(case: RunCase) -> RunRecord:
    """Run ``case`` on the nonlinear plant (:func:`cmdlib.closedloop.run_scenario`) and keep what is shown."""
    result = closedloop.run_scenario(case.scenario, n_c=case.n_c, settings=case.settings(),
                                     params=_MODELS[case.model])
    summary = {k: v for k, v in result.summary().items() if k not in _WALL_CLOCK}
    state = {name: result.state(name) for name in (case.axis, "theta_p", f"v_{case.axis}")}
    return RunRecord(t=result.t.copy(), position=state[case.axis],
                     reference=result.ref[:, REFERENCE_NAMES.index(f"r_{case.axis}")].copy(),
                     theta_p=state["theta_p"], velocity=state[f"v_{case.axis}"], tau=result.u.copy(),
                     summary=summary)


def _run_version() -> str:
    return code_version(sys.modules[__name__], closedloop)


def compute_explorer_data(*, executor: Any = None, max_workers: int | None = None, progress: bool = True,
                          refresh: bool = False) -> ExplorerData:
    """Every case of both grids, computed (or read from the cache) through ``run_sweep`` (its arguments).

    Returns
    -------
    ExplorerData
        With ``timing``: per explorer the wall time, the number of cases computed and the executor.
    """
    sweeps = {
        "sections": section_sweep([c.spec() for c in section_cases()], executor=executor, max_workers=max_workers,
                                  progress=progress, refresh=refresh),
        "runs": run_sweep(compute_run, run_cases(), executor=executor, max_workers=max_workers, progress=progress,
                          cache_namespace=_NS_RUN, version=_run_version(), refresh=refresh,
                          desc="explorer runs"),
    }
    timing = {name: {"cases": len(s), "computed": s.n_computed, "wall_time_s": s.wall_time_s,
                     "executor": s.executor} for name, s in sweeps.items()}
    return ExplorerData(sections=tuple(section_record(r) for r in sweeps["sections"]),
                        runs=tuple(sweeps["runs"]), timing=timing)


@dataclass(frozen=True, eq=False)
class ExplorerData:
    """The stored cases: ``sections`` in the order of :func:`section_cases`, ``runs`` in the order of
    :func:`run_cases`; ``timing`` how long the computation took (see :func:`compute_explorer_data`)."""

    sections: tuple
    runs: tuple
    timing: dict

    def section(self, case: SectionCase) -> StoredSection:
        """The stored section of ``case``."""
        return self.sections[section_cases().index(case)]

    def run(self, case: RunCase) -> RunRecord:
        """The stored run of ``case``."""
        return self.runs[run_cases().index(case)]


def _concat(arrays: list) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.cumsum([0] + [len(a) for a in arrays])
    return np.concatenate(arrays), offsets


def _split(values: np.ndarray, offsets: np.ndarray) -> list:
    return [values[a:b] for a, b in zip(offsets[:-1], offsets[1:])]


def _npz_bytes(data: ExplorerData) -> bytes:
    arrays = {}
    arrays["section_vertices"], arrays["section_offsets"] = _concat([s.vertices for s in data.sections])
    for name in ("area", "coverage", "covers", "mas_rows", "n_s", "dof"):
        arrays[f"section_{name}"] = np.array([getattr(s, name) for s in data.sections])
    for name in ("t", "position", "reference", "theta_p", "velocity", "tau"):
        arrays[f"run_{name}"], arrays["run_offsets"] = _concat([getattr(r, name) for r in data.runs])
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def write_explorer_data(directory: str | os.PathLike = EXPLORER_DIR, *, executor: Any = None,
                        max_workers: int | None = None, progress: bool = True, refresh: bool = False) -> dict:
    """Compute (:func:`compute_explorer_data`, its arguments) and store every case in ``directory``.

    Writes ``explorer.npz`` (the arrays) and ``manifest.json`` (format, grids, paper configuration,
    code version, machine load, timing, the run summaries and the SHA-256 of the npz).

    Returns
    -------
    dict
        The manifest.
    """
    load = os.getloadavg()[0]
    data = compute_explorer_data(executor=executor, max_workers=max_workers, progress=progress, refresh=refresh)
    payload = _npz_bytes(data)
    manifest = {
        "format": _FORMAT, "section_grid": SECTION_GRID, "run_grid": RUN_GRID, "paper_section": PAPER_SECTION,
        "paper_run": PAPER_RUN, "code_version": _run_version(), "cpu_count": os.cpu_count(),
        "load_average_at_start": load, "timing": data.timing,
        "run_summaries": [r.summary for r in data.runs],
        "files": {_NPZ: {"bytes": len(payload), "sha256": hashlib.sha256(payload).hexdigest()}},
        "written": time.strftime("%Y-%m-%d %H:%M:%S %z"),
    }
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_bytes(directory / _NPZ, payload)
    write_json(directory / _MANIFEST, to_jsonable(manifest))
    return manifest


def load_explorer_data(directory: str | os.PathLike = EXPLORER_DIR) -> ExplorerData:
    """The explorer data stored in ``directory`` (default the committed ones), verified.

    Raises
    ------
    ValueError
        If a file is missing, its SHA-256 or size differs from the manifest's, or the stored grids
        are not those of :data:`SECTION_GRID` and :data:`RUN_GRID`.
    """
    directory = Path(directory)
    path = directory / _MANIFEST
    if not path.is_file():
        raise ValueError(f"directory {directory} holds no explorer data ({_MANIFEST} missing)")
    manifest = json.loads(path.read_text())
    grids = json.loads(json.dumps({"section_grid": SECTION_GRID, "run_grid": RUN_GRID}))
    if manifest.get("format") != _FORMAT or {k: manifest.get(k) for k in grids} != grids:
        raise ValueError(f"{path}: format or grids differ from this code's; rerun write_explorer_data")
    payload = (directory / _NPZ).read_bytes()
    expected = manifest["files"][_NPZ]
    if len(payload) != expected["bytes"] or hashlib.sha256(payload).hexdigest() != expected["sha256"]:
        raise ValueError(f"{directory / _NPZ}: SHA-256 differs from the manifest's (a damaged or edited file)")
    with np.load(io.BytesIO(payload), allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    sections = tuple(
        StoredSection(vertices=v, area=float(area), coverage=float(cov), covers=bool(c), mas_rows=int(m),
                      n_s=int(ns), dof=int(d))
        for v, area, cov, c, m, ns, d in zip(_split(a["section_vertices"], a["section_offsets"]),
                                             a["section_area"], a["section_coverage"], a["section_covers"],
                                             a["section_mas_rows"], a["section_n_s"], a["section_dof"]))
    columns = [_split(a[f"run_{n}"], a["run_offsets"]) for n in ("t", "position", "reference", "theta_p",
                                                                 "velocity", "tau")]
    runs = tuple(RunRecord(*cols, summary=s) for *cols, s in zip(*columns, manifest["run_summaries"]))
    if len(sections) != len(section_cases()) or len(runs) != len(run_cases()):
        raise ValueError(f"{directory}: {len(sections)} sections and {len(runs)} runs stored, the grids have "
                         f"{len(section_cases())} and {len(run_cases())}")
    return ExplorerData(sections=sections, runs=runs, timing=manifest["timing"])


if __name__ == "__main__":  # python -m cmdlib.analysis.explorer (make explorer-data): recompute data/explorer/
    import cmdlib.analysis.explorer as explorer  # under its own name: run_sweep sends compute_run by name

    explorer.write_explorer_data()
