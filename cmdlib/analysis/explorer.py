"""The precomputed cases of the book's two explorers, kept as a committed snapshot (``data/studies/``).

- the **section explorer** (Sections III-D/G/H, Figs 5-6): the MCAS section over (v_y, theta_p) for
  every :class:`SectionCase` of :data:`SECTION_GRID` (n_c, a scale of Q's position weights, a scale
  of R, the settings of Fig 5 or Fig 6, the plane through the origin or through theta_p_dot =
  4 rad/s), computed by :func:`cmdlib.analysis.sections.section_sweep`;
- the **run explorer** (Section IV): the closed loop of every :class:`RunCase` of :data:`RUN_GRID`
  (scenario, n_c, torque limit, model), computed by :func:`compute_run` through
  :func:`cmdlib.analysis.sweep.run_sweep`.

Both sweeps are cached and run on any executor. :func:`explorer_data` keeps the result as a
:func:`cmdlib.cache.snapshot` that the book reads (``make explorer-data`` recomputes it) and draws
with :mod:`cmdlib.plots.explorer`; ``tests/test_explorer.py`` requires a few recomputed cases equal
to the stored ones.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmdlib import closedloop
from cmdlib.analysis.feasibility import figure_settings
from cmdlib.analysis.sections import HATCHED, SectionResult, SectionSpec, section_sweep
from cmdlib.analysis.sweep import run_sweep
from cmdlib.cache import code_version, snapshot
from cmdlib.controller import paper_settings
from cmdlib.model import PROTOTYPE_MODEL, REFERENCE_NAMES, STATE_NAMES
from cmdlib.paper import FIG5, FIG6, SCENARIO, SIMULATION

__all__ = ["SECTION_GRID", "RUN_GRID", "PAPER_SECTION", "PAPER_RUN", "SNAPSHOT_NAMESPACE", "SectionCase", "RunCase",
           "StoredSection", "RunRecord", "section_cases", "run_cases", "section_record", "compute_run",
           "ExplorerData", "compute_explorer_data", "explorer_data"]

#: The section explorer's grid: every combination is one stored section.
SECTION_GRID = {"n_c": (1, 2, 4, 8, 12, 16, 20, 28), "q_scale": (0.1, 1.0, 10.0), "r_scale": (0.1, 1.0, 10.0),
                "figure": ("fig5", "fig6"), "plane": ("origin", "theta_p_dot")}
#: The run explorer's grid: every combination is one stored closed loop.
RUN_GRID = {"scenario": ("step-y", "step-x", "disturbance-vy", "figure8"), "n_c": (4, 10, 16, 28),
            "torque": (0.05, 0.1, 0.2), "model": ("table1", "prototype")}
#: The paper's own configuration on each grid (the figures' weights; the simulation settings).
PAPER_SECTION = {"q_scale": 1.0, "r_scale": 1.0}
PAPER_RUN = {"n_c": 10, "torque": 0.1, "model": "table1"}
#: Namespace of the committed snapshot (``data/studies/explorer-book/``) and its format's version
#: (raise it when :class:`ExplorerData` changes).
SNAPSHOT_NAMESPACE = "explorer-book"
SNAPSHOT_VERSION = "1"

_MODELS = {"table1": None, "prototype": PROTOTYPE_MODEL}
_PLANES = {"origin": (), "theta_p_dot": HATCHED}
_POSITIONS = ("x", "y", "phi")  # the weights of Q that q_scale multiplies
_NS_RUN = "explorer-run"
#: summary entries that are wall-clock measurements (not a function of the case): not stored
_WALL_CLOCK = ("timing", "solve_time_median", "solve_time_max", "step_time_median", "step_time_max",
               "step_time_peak_at", "step_time_max_after_first")


def _check_grid(case, grid: dict) -> None:
    for name, allowed in grid.items():
        if getattr(case, name) not in allowed:
            raise ValueError(f"{name} must be one of {allowed}, got {getattr(case, name)!r}")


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
        _check_grid(self, SECTION_GRID)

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
        _check_grid(self, RUN_GRID)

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


@dataclass(frozen=True, eq=False)
class ExplorerData:
    """The stored cases: ``sections`` in the order of :func:`section_cases`, ``runs`` in the order of
    :func:`run_cases`; ``timing`` per explorer the cases, how many were computed (not read from the
    cache), the wall time (s) and the executor, and the machine's cores and load when it started;
    ``computed_with`` the code version that computed them."""

    sections: tuple
    runs: tuple
    timing: dict
    computed_with: str

    def section(self, case: SectionCase) -> StoredSection:
        """The stored section of ``case``."""
        return self.sections[section_cases().index(case)]

    def run(self, case: RunCase) -> RunRecord:
        """The stored run of ``case``."""
        return self.runs[run_cases().index(case)]


def compute_explorer_data(*, executor: Any = None, max_workers: int | None = None, progress: bool = True,
                          refresh: bool = False) -> ExplorerData:
    """Every case of both grids, computed (or read from ``data/cache/``) through ``run_sweep`` (its arguments)."""
    load = os.getloadavg()[0]
    sweeps = {
        "sections": section_sweep([c.spec() for c in section_cases()], executor=executor, max_workers=max_workers,
                                  progress=progress, refresh=refresh),
        "runs": run_sweep(compute_run, run_cases(), executor=executor, max_workers=max_workers, progress=progress,
                          cache_namespace=_NS_RUN, version=_run_version(), refresh=refresh,
                          desc="explorer runs"),
    }
    timing = {name: {"cases": len(s), "computed": s.n_computed, "wall_time_s": s.wall_time_s,
                     "executor": s.executor} for name, s in sweeps.items()}
    timing["machine"] = {"cpu_count": os.cpu_count(), "load_average_at_start": load}
    return ExplorerData(sections=tuple(section_record(r) for r in sweeps["sections"]), runs=tuple(sweeps["runs"]),
                        timing=timing, computed_with=_run_version())


def _snapshot_settings() -> dict:
    """What the stored cases depend on besides the code: the grids and the paper's settings."""
    return {"section_grid": SECTION_GRID, "run_grid": RUN_GRID, "fig5": dict(FIG5), "fig6": dict(FIG6),
            "simulation": dict(SIMULATION), "scenario": dict(SCENARIO)}


def explorer_data(*, executor: Any = None, max_workers: int | None = None, progress: bool = True,
                  refresh: bool = False, root: str | os.PathLike | None = None) -> ExplorerData:
    """The explorers' cases from the committed snapshot (``refresh``: recomputed and stored again): a
    :func:`cmdlib.cache.snapshot` keyed by :func:`_snapshot_settings`, verified on load; computed by
    :func:`compute_explorer_data` (``executor``, ``max_workers``, ``progress``) when missing or refreshed.
    """
    return snapshot(SNAPSHOT_NAMESPACE, _snapshot_settings(),
                    lambda: compute_explorer_data(executor=executor, max_workers=max_workers, progress=progress),
                    version=SNAPSHOT_VERSION, refresh=refresh, root=root)


if __name__ == "__main__":  # python -m cmdlib.analysis.explorer (make explorer-data): recompute the snapshot
    import cmdlib.analysis.explorer as explorer  # under its own name: run_sweep sends compute_run by name

    explorer.explorer_data(refresh=True)
