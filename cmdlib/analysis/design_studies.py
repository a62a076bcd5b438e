r"""Studies of the Section III design choices (departures D7-D9, III-G, Section IV): the runs and tables
of the controller chapter.  Each study either runs closed loops (``*_runs``) or builds table rows from
runs or designs (``*_rows``), so the rows can be checked on short runs without re-running the scenarios.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from cmdlib.closedloop import SimulationResult, final_tracking_error, overshoot, run_scenario
from cmdlib.controller import ControllerDesign, ControllerSettings, design_controller
from cmdlib.model import OUTPUT_NAMES

__all__ = ["D8_CASES", "PAPER_DOF", "cinf_weight_runs", "cinf_weight_rows", "output_start_runs", "output_start_rows",
           "mas_eps_rows", "dof_rows", "slack_ordering_rows", "plant_summaries"]

#: (scenario, output state) pairs of the D8 comparison: each step and the state it pushes.
D8_CASES = (("step-x", "v_x"), ("step-phi", "phi_dot"), ("step-y", "v_y"))
#: The paper's degree-of-freedom statements of Section III-G, by slack scheme.
PAPER_DOF = {"none": "52 (= 4 n_c + n_s: the 12 shared slacks, no c_inf)", "shared": "n_s = 12",
             "individual": "142 (= 52 + 90)"}

_AXES = {"x": 0, "y": 1, "phi": 2}


def _eps_label(eps: float) -> str:
    """``1e-3`` for 0.001 (a power of ten in short form)."""
    return f"{eps:.0e}".replace("e-0", "e-").replace("e+0", "e")


def cinf_weight_runs(settings: ControllerSettings, weights: Sequence[float] = (50.0, 500.0, 5000.0), *,
                     scenario: str = "step-y", progress: bool = False,
                     run: Callable[..., SimulationResult] = run_scenario) -> dict[float, SimulationResult]:
    """Run ``scenario`` at each weight :math:`W` of :math:`c_\\infty` (D7): ``{W: SimulationResult}``.

    Only ``settings.c_inf_weight`` is replaced; ``run(scenario, settings=..., progress=...)`` is
    the runner (default :func:`cmdlib.closedloop.run_scenario`; a shorter one for tests).
    """
    return {float(W): run(scenario, settings=dataclasses.replace(settings, c_inf_weight=float(W)), progress=progress)
            for W in weights}


def cinf_weight_rows(runs: Mapping[float, SimulationResult], reference: float = 500.0,
                     axis: str = "y") -> list[dict[str, Any]]:
    """Rows comparing the runs of :func:`cinf_weight_runs` (all of one length) with that at ``reference``.

    Per weight: the largest differences of the position along ``axis``, :math:`\\theta_p` and the
    input from the reference run, the peak :math:`|c_\\infty|`, the overshoot and the final error.
    """
    ref, i = runs[reference], _AXES[axis]
    unit = "rad" if axis == "phi" else "m"
    return [{"W": W, f"max abs({axis} - {axis}_{reference:g}) ({unit})": float(np.abs(res.x[:, i] - ref.x[:, i]).max()),
             f"max abs(theta_p - theta_p_{reference:g}) (rad)": float(np.abs(res.x[:, 3] - ref.x[:, 3]).max()),
             f"max abs(u - u_{reference:g}) (N m)": float(np.abs(res.u - ref.u).max()),
             "peak abs(c_inf) (N m)": float(np.abs(res.c_inf).max()), f"overshoot ({unit})": overshoot(res, axis),
             f"final abs({axis} - r_{axis}) ({unit})": float(abs(final_tracking_error(res)[i]))}
            for W, res in runs.items()]


def output_start_runs(settings: ControllerSettings, cases: Sequence[tuple[str, str]] = D8_CASES, *,
                      progress: bool = False, run: Callable[..., SimulationResult] = run_scenario
                      ) -> dict[tuple[str, str], SimulationResult]:
    """Run each (scenario, output state) of ``cases`` with the output rows from the current state
    (``settings.output_start``, "0 (default)") and from the next (D8): keyed (scenario, label)."""
    variants = {"0 (default)": settings, "1": dataclasses.replace(settings, output_start=1)}
    return {(name, label): run(name, settings=s, progress=progress) for name, _ in cases for label, s in variants.items()}


def output_start_rows(runs: Mapping[tuple[str, str], SimulationResult], settings: ControllerSettings,
                      cases: Sequence[tuple[str, str]] = D8_CASES) -> list[dict[str, Any]]:
    """Rows of the D8 comparison: per (scenario, variant) of :func:`output_start_runs`, the case's
    state, its limit in ``settings`` and its largest absolute value."""
    labels = list(dict.fromkeys(label for _, label in runs))
    limits = settings.limits.output_vector
    return [{"scenario": name, "output_start": label, "state": state, "limit": limits[OUTPUT_NAMES.index(state)],
             "max abs(state)": runs[name, label].summary()["max_abs_output"][state]}
            for name, state in cases for label in labels]


def mas_eps_rows(settings: ControllerSettings, eps: Sequence[float] = (1e-2, 1e-3, 1e-6), *,
                 reference: ControllerDesign | None = None) -> list[dict[str, Any]]:
    """The MAS at each tightening :math:`\\epsilon` of ``eps`` against that of ``reference`` (D9).

    Per :math:`\\epsilon`: row count, determinedness, convergence and whether ``F`` is identical to
    the reference's (default: the design of ``settings``).
    """
    ref = (reference if reference is not None else design_controller(settings)).mas
    rows = []
    for e in eps:
        mas = design_controller(dataclasses.replace(settings, mas_eps=float(e))).mas
        rows.append({"eps": float(e), "rows": mas.n_rows, "determinedness": mas.determinedness,
                     "converged": mas.converged, f"identical to eps = {_eps_label(settings.mas_eps)}":
                     mas.F.shape == ref.F.shape and bool(np.array_equal(mas.F, ref.F))})
    return rows


def dof_rows(settings: ControllerSettings, *, design: ControllerDesign | None = None) -> list[dict[str, Any]]:
    """Degrees of freedom of each slack scheme (none, shared, individual), built and counted (III-G).

    Per scheme: perturbation, :math:`c_\\infty` and slack columns, the DoF of the built design,
    the count of ``design.dof_by_scheme()`` (default: the design of ``settings``) and the paper's
    statement.
    """
    counts = (design if design is not None else design_controller(settings)).dof_by_scheme()
    designs = {name: design_controller(dataclasses.replace(settings, slack=name)) for name in PAPER_DOF}
    return [{"scheme": name, "c_hat": 4 * d.n_c, "c_inf": d.layout.n_cinf, "slacks n_s": d.n_s, "DoF": d.dof,
             "dof_by_scheme()": counts[name], "paper": PAPER_DOF[name]} for name, d in designs.items()]


def slack_ordering_rows(orderings: Mapping[str, ControllerSettings],
                        scenarios: Sequence[str] = ("step-y", "step-x"), *, progress: bool = False,
                        run: Callable[..., SimulationResult] = run_scenario) -> list[dict[str, Any]]:
    """Largest ``|v_x|``, ``|v_y|`` and ``|theta_p|`` per (label, scenario) for each slack-weight
    setting of ``orderings`` (III-G); ``run`` as in :func:`cinf_weight_runs`."""
    rows = []
    for label, s in orderings.items():
        for name in scenarios:
            out = run(name, settings=s, progress=progress).summary()["max_abs_output"]
            rows.append({"shared weights (theta_p, v_x, v_y, phi_dot)": label, "scenario": name,
                         "max abs(v_x) (m/s)": out["v_x"], "max abs(v_y) (m/s)": out["v_y"],
                         "max abs(theta_p) (rad)": out["theta_p"]})
    return rows


def plant_summaries(nonlinear: Mapping[str, Mapping], linear: Mapping[str, Mapping]) -> dict[str, Mapping]:
    """Interleave the run summaries of the nonlinear and the linear plant as ``{"name, nonlinear": ...,
    "name, linear": ...}`` in the order of ``linear`` (for :func:`cmdlib.closedloop.summary_rows`)."""
    missing = set(linear) - set(nonlinear)
    if missing:
        raise KeyError(f"no nonlinear summary for {sorted(missing)}")
    return {f"{name}, {plant}": summary for name in linear
            for plant, summary in (("nonlinear", nonlinear[name]), ("linear", linear[name]))}
