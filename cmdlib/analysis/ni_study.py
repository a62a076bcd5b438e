"""Fig 4 (Section III-G): regulation from v_y = 2 x its limit for several individual-slack horizons n_i.

With individual slacks for the first n_i predicted steps and one shared slack per output for
the rest of the horizon, the paper compares n_i = 1, 2, 3 in regulation from v_y twice its
limit and reports "a large variation in the time taken to reestablish constraint
satisfaction": :func:`ni_comparison` runs the closed loops and measures when the output
constraints hold again.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cmdlib import closedloop
from cmdlib.analysis.experiment import settling_time
from cmdlib.analysis.feasibility import state_index
from cmdlib.cache import code_version
from cmdlib.analysis.sweep import run_sweep
from cmdlib.closedloop import constant_reference, simulate
from cmdlib.controller import ControllerSettings, DualModeMPC, design_controller, paper_settings
from cmdlib.model import N_X, STATE_NAMES
from cmdlib.paper import SCENARIO, SIMULATION

__all__ = ["FIG4_V_Y_FACTOR", "NiRunSpec", "NiRun", "simulate_ni_run", "constraint_recovery_time",
           "ni_comparison", "ni_table"]

#: Initial v_y of Fig 4 as a multiple of the v_y limit (twice the limit).
FIG4_V_Y_FACTOR = SCENARIO["disturbance_v_y"] / SIMULATION["v_y"]
_NS_NI = "feasibility-ni"


@dataclass(frozen=True)
class NiRunSpec:
    """One regulation run of Fig 4 (validated)."""

    settings: Any                           # ControllerSettings, n_i already set
    v_y_factor: float = FIG4_V_Y_FACTOR     # initial v_y as a multiple of its limit
    duration: float = 4.0                   # s
    plant: str = "nonlinear"                # or "linear"
    backend: str = "daqp"

    def __post_init__(self) -> None:
        if not isinstance(self.settings, ControllerSettings):
            raise ValueError(f"settings must be a ControllerSettings, got {type(self.settings).__name__}")
        for name in ("v_y_factor", "duration"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or (name == "duration" and v <= 0):
                raise ValueError(f"{name} must be finite{' and > 0' if name == 'duration' else ''}, "
                                 f"got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if self.plant not in ("nonlinear", "linear"):
            raise ValueError(f"plant must be 'nonlinear' or 'linear', got {self.plant!r}")


def simulate_ni_run(spec: NiRunSpec):
    """Regulation from v_y = factor x limit at the origin reference: the SimulationResult of ``spec``."""
    design = design_controller(spec.settings)
    x0 = np.zeros(N_X)
    x0[STATE_NAMES.index("v_y")] = spec.v_y_factor * spec.settings.limits.v_y
    return simulate(DualModeMPC(design, backend=spec.backend), x0, constant_reference((0.0, 0.0, 0.0)),
                    spec.duration, plant=spec.plant, name=f"fig4-n_i={spec.settings.n_i}")


def constraint_recovery_time(result, *, tol: float = 1e-3, states: Sequence[str] | None = None,
                             final: bool = False) -> float | None:
    """Time at which the output constraints are satisfied again (Fig 4).

    ``tol`` is the allowed excess in the units of each state (1 mrad, 1 mm/s: above the QP
    tolerances, below what the figures resolve); ``states`` the softly constrained states checked
    (default all four).  ``final`` False: the first instant with every state within its limit; True:
    the first instant from which they stay there to the end
    (:func:`~cmdlib.analysis.experiment.settling_time`).  None if that never happens.
    """
    limits = result.settings.get("output_limits") or {}
    names = tuple(limits) if states is None else tuple(states)
    ok = np.ones(result.t.shape[0], dtype=bool)
    for name in names:
        if name not in limits:
            raise ValueError(f"result has no limit for {name!r}; limits: {sorted(limits)}")
        ok &= np.abs(result.x[:, state_index(name)]) <= float(limits[name]) + tol
    if final:
        return settling_time(result.t, ok)
    good = np.flatnonzero(ok)
    return float(result.t[good[0]]) if good.size else None


@dataclass(frozen=True, eq=False)
class NiRun:
    """One run of the Fig 4 comparison."""

    n_i: int  # individual-slack horizon of theta_p and v_y
    result: Any
    recovery_time: float | None  # :func:`constraint_recovery_time` (s): end of the initial violation
    final_recovery_time: float | None  # the same with final=True: constraints hold from then on
    peak: dict = field(default_factory=dict)  # largest |theta_p| (rad) and |v_y| (m/s) of the run


def ni_comparison(n_i_values: Sequence[int] = SCENARIO["n_i_values"], *, base=None,
                  v_y_factor: float = FIG4_V_Y_FACTOR, duration: float = 4.0, plant: str = "nonlinear",
                  backend: str = "daqp", executor: Any = None, max_workers: int | None = None,
                  progress: bool = True, refresh: bool = False) -> list[NiRun]:
    """Fig 4: regulation from v_y = 2 x its limit for several individual-slack horizons n_i.

    The paper's n_i = 1, 2, 3 is applied to theta_p and v_y (``n_i = (n, 1, n, 1)`` in the
    order theta_p, v_x, v_y, phi_dot; v_x and phi_dot keep 1, the paper's value for them, so
    n = 1 is "n_i = 1 for all states"). Runs go through :func:`cmdlib.closedloop.simulate` and
    are cached by :func:`cmdlib.analysis.sweep.run_sweep` (``executor``, ``max_workers``,
    ``progress``, ``refresh``); ``base`` defaults to :func:`cmdlib.controller.paper_settings` (n_c =
    10); ``v_y_factor``, ``duration``, ``plant``, ``backend`` as in :class:`NiRunSpec`.
    """
    base = paper_settings() if base is None else base
    specs = [NiRunSpec(dataclasses.replace(base, n_i=(int(n), min(1, int(n)), int(n), min(1, int(n)))),
                       v_y_factor=v_y_factor, duration=duration, plant=plant, backend=backend)
             for n in n_i_values]
    sweep = run_sweep(simulate_ni_run, specs, executor=executor, max_workers=max_workers, progress=progress,
                      cache_namespace=_NS_NI, version=code_version(sys.modules[__name__], closedloop), refresh=refresh,
                      desc="Fig 4 runs")
    return [NiRun(n_i=int(n), result=res, recovery_time=constraint_recovery_time(res),
                  final_recovery_time=constraint_recovery_time(res, final=True),
                  peak={s: float(np.max(np.abs(res.state(s)))) for s in ("theta_p", "v_y")})
            for n, res in zip(n_i_values, sweep)]


def ni_table(runs: Sequence[NiRun]) -> list[dict]:
    """The Fig 4 comparison, one row per :class:`NiRun`: recovery time, peaks, slacks, failed solves."""
    return [{"n_i": r.n_i, "constraints re-established at (s)": r.recovery_time,
             "and kept from (s)": r.final_recovery_time,
             "peak |theta_p| (rad)": r.peak["theta_p"], "peak |v_y| (m/s)": r.peak["v_y"],
             "n_s": int(r.result.slack.shape[1]), "failed QP solves": int(np.sum(~r.result.success))}
            for r in runs]
