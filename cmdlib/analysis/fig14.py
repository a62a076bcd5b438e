"""The steady x offset of Fig. 14 and the two remedies Section V names.

On the experiment-like plant (:mod:`cmdlib.analysis.experiment`) the roller and axle friction
(:class:`cmdlib.model.CoulombFriction`) stop the robot short of the x step: the offset lies in
the band where the controller's static force cannot overcome the Coulomb friction
(:func:`friction_band`, :func:`friction_scan`). Section V's remedies are integral action through
a disturbance observer (:func:`cmdlib.controller.offset_free_controller`; :func:`offset_free_study`
at several observer time constants) and friction in the prediction model (the damping identified
in :mod:`cmdlib.analysis.identification`); :func:`fig14_comparison` runs the plain MPC, each
remedy and both on the same step. Chapters: ``05_experiment``, ``06_beyond``, ``09_attribution``.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cmdlib import closedloop
from cmdlib.cache import cached, code_version
from cmdlib.closedloop import input_violation, scenario_settings
from cmdlib.controller import INPUT_LIMIT_TOL, DualModeMPC, design_controller, offset_free_design
from cmdlib.controller.offset_free import offset_free_controller
from cmdlib.model import TABLE_I_MODEL, CoulombFriction, Model, input_map
from cmdlib.paper import SCENARIO
from cmdlib.params import RobotParams
from cmdlib.validate import check_pos

from . import experiment, uncertainty
from .experiment import ExperimentSettings, design_for, prototype_settings, run_experiment, settling_time, \
    steady_state_offset

__all__ = ["friction_band", "friction_scan", "FIG14_VARIANTS", "fig14_run", "fig14_comparison", "fig14_rows",
           "offset_free_study", "offset_free_rows"]

#: The four controllers of :func:`fig14_comparison`.
FIG14_VARIANTS = ("plain MPC", "observer", "friction-aware prediction", "both")


def friction_band(friction: CoulombFriction, design, params: RobotParams | None = None) -> float:
    """Half-width (m) of the x band in which Coulomb friction can hold the robot against the controller.

    At rest with every other state on target the controller (13) pushes with the generalised x
    force ``k_x e``, ``k_x = |H_x K_x|`` (row x of ``H(0)``, column x of the ``design``'s ``K``);
    the Coulomb friction resists with at most ``F = F_roller sum_i 1 / |sin alpha_i| + T_axle
    sum_i |H_x,i|``, so a robot that comes to rest stays within ``|e| <= F / k_x`` (``params``:
    the plant's, Table I).
    """
    p = RobotParams() if params is None else params
    H = input_map(np.zeros(4), p)
    coulomb = friction.roller_coulomb_torque / friction.roller_radius * float(np.sum(1.0 / np.abs(np.sin(p.alpha))))
    coulomb += friction.axle_coulomb_torque * float(np.sum(np.abs(H[0])))
    return coulomb / abs(float(H[0] @ np.asarray(design.K)[:, 0]))


def friction_scan(scales: Sequence[float], *, scenario: str = "step-x", friction: CoulombFriction | None = None,
                  duration: float | None = None) -> list[dict]:
    """The x offset that ``friction.scaled(k)`` (default :class:`CoulombFriction`) leaves alone (35 ms loop,
    no noise or delay, Table I plant), per scale ``k``: ``friction scale``, ``x offset, last 0.5 s (mm)``,
    ``friction band (mm)`` (:func:`friction_band`) and ``RHS evaluations per interval`` (the integrator's
    cost of the friction law)."""
    base = CoulombFriction() if friction is None else friction
    design = design_for(scenario_settings(scenario))
    rows = []
    for k in scales:
        fr = base.scaled(k)
        res = run_experiment(scenario, ExperimentSettings(friction=fr), design=design, duration=duration)
        rows.append({"friction scale": k, "x offset, last 0.5 s (mm)": 1e3 * steady_state_offset(res, "x"),
                     "friction band (mm)": 1e3 * friction_band(fr, design),
                     "RHS evaluations per interval": res.timing["rhs_evaluations"] / res.n_samples})
    return rows


def _controller(variant: str, model: Model, es: ExperimentSettings, cs, margin: float, time_constant: float):
    """The controller of one :data:`FIG14_VARIANTS` entry."""
    pred = model if variant in ("friction-aware prediction", "both") else TABLE_I_MODEL
    if variant in ("observer", "both"):
        return offset_free_controller(cs, margin=margin, time_constant=time_constant, period=es.update_period,
                                      delay_samples=es.delay_samples, params=pred)
    return DualModeMPC(design_controller(cs, pred))


def fig14_run(variant: str, model: Model, *, settings: ExperimentSettings | None = None, duration: float = 14.0,
              margin: float = 0.02, time_constant: float = 10.0) -> dict:
    """One controller on the x step of Fig 14 on the experiment-like plant (cached on disk).

    ``variant``, one of :data:`FIG14_VARIANTS`: the paper's MPC on Table I; the observer on the
    design tightened by ``margin`` (N m); the MPC designed on ``model`` (the friction-aware
    prediction model, e.g. :func:`cmdlib.analysis.identification.identified_model`); the observer on
    ``model``'s design.  ``settings`` default :func:`cmdlib.analysis.experiment.prototype_settings`;
    ``duration`` and the observer's ``time_constant`` in s.  Returns ``t``, ``error`` (x - r_x, m),
    ``max_abs_u`` (applied, per instant, N m), ``input_violation`` (the MPC's largest excess over its
    design limit before the safety clip, N m), ``design_torque`` and ``torque_limit`` (the design's
    and the plant's limit, N m), ``step_time`` (s), ``variant``.
    """
    if variant not in FIG14_VARIANTS:
        raise ValueError(f"variant must be one of {FIG14_VARIANTS}, got {variant!r}")
    es = prototype_settings() if settings is None else settings
    duration, margin, time_constant = (check_pos(n, v) for n, v in (("duration", duration), ("margin", margin),
                                                                       ("time_constant", time_constant)))

    def compute() -> dict:
        cs = scenario_settings("step-x")
        ctrl = _controller(variant, model, es, cs, margin, time_constant)
        res = run_experiment("step-x", es, duration=duration, controller=ctrl)
        return {"variant": variant, "t": np.asarray(res.t), "error": res.x[:, 0] - res.ref[:, 0],
                "max_abs_u": np.abs(res.u).max(axis=1), "input_violation": input_violation(res),
                "design_torque": float(ctrl.design.settings.limits.torque),
                "torque_limit": float(cs.limits.torque), "step_time": float(SCENARIO["step_time"])}

    key = {"variant": variant, "model": model, "settings": es, "duration": duration, "margin": margin,
           "time_constant": time_constant}
    version = code_version(sys.modules[__name__], closedloop, experiment, uncertainty)
    return cached("fig14-run", key, compute, version=version)


def fig14_comparison(model: Model, **kwargs) -> dict:
    """:func:`fig14_run` of every variant of :data:`FIG14_VARIANTS`: ``{variant: run}``."""
    return {v: fig14_run(v, model, **kwargs) for v in FIG14_VARIANTS}


def fig14_rows(runs: Mapping[str, dict], *, after: Sequence[float] = (4.0, 8.0, 12.0),
               band: float = 2e-3) -> list[dict]:
    """The offsets ``x - r_x`` (mm) ``after`` the step (s), the settling time into ``band`` (m; None: not
    settled by the end) and the torques of each run of :func:`fig14_comparison` (variant -> run): rows
    ``controller``, ``offset <a> s after the step (mm)``, ``settling time (s, <band> mm band)``, ``design
    torque limit (N m)``, ``max |tau| (N m)``, ``within the limit`` (the MPC's input needed no clip and
    the applied torque kept the plant's limit).
    """
    band = check_pos("band", band)
    rows = []
    for name, run in runs.items():
        t, e = np.asarray(run["t"]), np.asarray(run["error"])
        row = {"controller": name}
        for a in after:
            k = int(np.searchsorted(t, run["step_time"] + a - 1e-9))
            row[f"offset {a:g} s after the step (mm)"] = 1e3 * float(e[min(k, len(e) - 1)])
        settled = settling_time(t, np.abs(e) <= band)
        row[f"settling time (s, {band * 1e3:g} mm band)"] = (None if settled is None
                                                              else max(settled - run["step_time"], 0.0))
        peak = float(np.max(run["max_abs_u"]))
        row.update({"design torque limit (N m)": run["design_torque"], "max |tau| (N m)": peak,
                    "within the limit": run["input_violation"] <= INPUT_LIMIT_TOL
                    and peak <= run["torque_limit"] + INPUT_LIMIT_TOL})
        rows.append(row)
    return rows


def offset_free_study(time_constants: Sequence[float], *, scenario: str = "step-x", settings: Any = None,
                      margin: float = 0.02, duration: float | None = None) -> dict:
    """The MPC without and with the disturbance observer (one run per observer time constant, s) on the
    experiment-like plant ``settings`` (default :func:`cmdlib.analysis.experiment.prototype_settings`).

    Every controller runs on the design tightened by ``margin`` (N m,
    :func:`cmdlib.controller.offset_free_design`), so the observer is the only difference.  Returns
    ``{"plain MPC": (result, controller), "observer, time constant <tc> s": ...}`` in that order.
    """
    es = prototype_settings() if settings is None else settings
    cs = scenario_settings(scenario)
    period = cs.Ts if es.update_period is None else es.update_period
    controllers = {"plain MPC": DualModeMPC(offset_free_design(cs, margin=margin))}
    for tc in time_constants:
        controllers[f"observer, time constant {tc:g} s"] = offset_free_controller(
            cs, margin=margin, time_constant=tc, period=period, delay_samples=es.delay_samples)
    return {name: (run_experiment(scenario, es, duration=duration, controller=c), c) for name, c in controllers.items()}


def offset_free_rows(runs: Mapping[str, tuple], *, axis: str = "x", check_at: float = 6.0,
                     settle_from: float = 4.0) -> list[dict]:
    """The tracking error (mm) along ``axis`` ("x" or "y") of each run (label -> (result, controller)) of
    :func:`offset_free_study`: ``controller``, ``<axis> error at <check_at> s (mm)``, ``<axis> error at
    the end (mm)``, ``mean abs(<axis> error) from <settle_from> s (mm)``, ``max abs(tau) (N m)``."""
    i = {"x": 0, "y": 1}.get(axis)
    if i is None:
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    rows = []
    for name, (res, _) in runs.items():
        e = res.x[:, i] - res.ref[:, i]
        rows.append({"controller": name,
                     f"{axis} error at {check_at:g} s (mm)": 1e3 * e[np.searchsorted(res.t, check_at)],
                     f"{axis} error at the end (mm)": 1e3 * e[-1],
                     f"mean abs({axis} error) from {settle_from:g} s (mm)":
                         1e3 * np.abs(e[res.t >= settle_from]).mean(), "max abs(tau) (N m)": np.abs(res.u).max()})
    return rows
