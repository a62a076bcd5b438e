r"""Friction in the prediction model (Section V's second remedy): identification and the Fig 14 study.

Section V leaves a small steady x offset in Fig 14 and names two remedies: integral action
through a disturbance observer (:class:`cmdlib.controller.OffsetFreeMPC`, studied in
:mod:`cmdlib.analysis.beyond`) or "incorporation of friction into the prediction model". This
module does the second: it identifies a linear damping model from closed-loop data of the
experiment-like plant (:mod:`cmdlib.analysis.experiment`: tanh-Coulomb plus viscous friction on
rollers and axles, measurement noise, one sample of delay, a 10 ms update), designs the
controller on Table I *plus* the identified damping (a :class:`cmdlib.model.Model` with a
:class:`cmdlib.model.ViscousFriction`), and compares four controllers on the x step of Fig 14.

The damping model
-----------------
The three viscous terms of :class:`cmdlib.model.ViscousFriction`, added to (11) as the
generalised force ``Q = -D(phi) zeta'`` (:mod:`cmdlib.model.friction`): ``k_vw`` on each axle
(``theta_i' - theta_p'``, motor and bearings between wheel and body), ``K_rw`` between each
wheel and the ground (``theta_i'``: with Table I's wheel layout it damps ``v_x``, ``v_y`` and
``phi'`` alike) and ``k_vr`` in the rollers (with Table I's layout a pure ``v_x`` damping,
``4 k_vr / (r_r r_w) + 4 k_vr / (r_r (r_w - r_r))``, the body velocity along the axle). The
roller radius ``r_r`` only scales ``k_vr``; the stand-in's (6 mm) is used.

Regressors (equation error over one loop interval)
--------------------------------------------------
For every interval ``[t_k, t_{k+1}]`` of a run (period ``T``, the 10 ms loop) the frictionless
Table I plant is integrated from the *measured* state ``x_k`` with the *applied* torque
``u_k`` (RK4, :data:`RK4_SUBSTEPS` substeps) to ``x_hat_{k+1}``. The friction force is linear
in the three coefficients and enters ``zeta''`` through ``M(zeta)^{-1}``, so, to first order
in ``T``,

.. math::  y_k = v_{k+1} - \hat v_{k+1} \approx T \sum_j \theta_j\, g_j(\bar x_k),
           \qquad \bar x_k = (x_k + x_{k+1}) / 2,

with ``v = (v_x, v_y, phi', theta_p')`` (measured) and ``g_j(x)`` the velocity rates that the
unit coefficient ``j`` adds to the plant at ``x`` (``f(x; e_j) - f(x; 0)``, evaluated exactly
with :class:`cmdlib.model.Plant`). Each of the four velocity rows is divided by the measurement
noise of that velocity (:data:`cmdlib.analysis.uncertainty.PROTOTYPE_NOISE_STD`), and the
coefficients solve a non-negative least-squares problem (``scipy.optimize.nnls``: friction
dissipates, and :class:`~cmdlib.model.ViscousFriction` accepts no negative coefficient). The
unconstrained least-squares solution is reported beside it.

Validation
----------
On held-out runs (other scenarios, other noise seeds) each model predicts the measured
velocities from the measured state and the applied torques, one interval ahead and
:data:`PREDICTION_HORIZON` intervals ahead (the recorded torques applied open loop): the
RMS error, weighted as in the fit, of Table I alone against Table I with the identified damping
(:func:`prediction_errors`).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from cmdlib import closedloop
from cmdlib.cache import cached, code_version
from cmdlib.closedloop import scenario_settings
from cmdlib.controller import DualModeMPC, OffsetFreeMPC, design_controller, observer_gain, offset_free_design
from cmdlib.model import TABLE_I_MODEL, FrictionForce, Model, Plant, ViscousFriction
from cmdlib.paper import SCENARIO
from cmdlib.params import TABLE_I

from . import experiment as experiment_module
from . import friction as friction_module
from . import uncertainty as uncertainty_module
from cmdlib.validate import check_count, check_pos
from .experiment import ExperimentSettings, prototype_settings, run_experiment
from .friction import Friction
from .uncertainty import PROTOTYPE_NOISE_STD

__all__ = [
    "DAMPING_TERMS", "TRAINING_RUNS", "VALIDATION_RUNS", "RK4_SUBSTEPS", "PREDICTION_HORIZON",
    "FIG14_VARIANTS", "RunData", "collect_run", "damping_regressors", "DampingFit", "fit_damping",
    "prediction_errors", "IdentificationStudy", "identification_study", "identified_model", "fit_rows",
    "validation_rows", "fig14_run", "fig14_comparison", "fig14_rows", "settling_time",
]

#: The coefficients identified, with what each damps (fields of :class:`cmdlib.model.ViscousFriction`).
DAMPING_TERMS = {
    "k_vw": "axles: theta_i' - theta_p' (N m s/rad)",
    "K_rw": "wheel-ground: theta_i' (v_x, v_y, phi') (N m s/rad)",
    "k_vr": "rollers: v_x, along the axle (N m s/rad)",
}
#: Runs the fit uses: (scenario, noise seed) on :func:`cmdlib.analysis.experiment.prototype_settings`.
TRAINING_RUNS = (("step-y", 11), ("step-phi", 12), ("figure8", 13))
#: Held-out runs of the validation (other scenarios, other seeds; "step-x" is Fig 14).
VALIDATION_RUNS = (("step-x", 21), ("disturbance-vy", 22))
#: RK4 substeps per loop interval of the prediction (10 ms / 4 = 2.5 ms; error < 1e-9 here).
RK4_SUBSTEPS = 4
#: Intervals of the open-loop prediction of the validation (0.1 s at the 10 ms loop).
PREDICTION_HORIZON = 10
#: The four controllers compared on the Fig 14 step (:func:`fig14_run`).
FIG14_VARIANTS = ("plain MPC", "observer", "friction-aware prediction", "both")

_NAMESPACE = "identification"
_VELOCITIES = slice(4, 8)
_WEIGHTS = 1.0 / np.asarray(PROTOTYPE_NOISE_STD)[_VELOCITIES]
_ROLLER_RADIUS = Friction().roller_radius


def _version() -> str:
    return code_version(sys.modules[__name__], closedloop, experiment_module, friction_module, uncertainty_module)


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class RunData:
    """One closed-loop run of the experiment-like plant, as the identification sees it.

    Attributes
    ----------
    scenario : str
    seed : int
        Noise seed of :func:`cmdlib.analysis.experiment.prototype_settings`.
    period : float
        Loop period, s.
    t : (N,) ndarray
    measured : (N, 8) ndarray
        The states the controller was given (with measurement noise).
    u : (N, 4) ndarray
        Torques applied over ``[t_k, t_{k+1})``.
    true : (N, 8) ndarray
        The plant's true states.
    """

    scenario: str
    seed: int
    period: float
    t: np.ndarray
    measured: np.ndarray
    u: np.ndarray
    true: np.ndarray


def collect_run(scenario: str, seed: int, *, duration: float | None = None) -> RunData:
    """A run of ``scenario`` on the prototype stand-in (noise seed ``seed``), cached on disk.

    Parameters
    ----------
    scenario : str
        A name of :func:`cmdlib.closedloop.scenario_names`.
    seed : int
        Noise seed.
    duration : float, optional
        Run length, s (default the scenario's).

    Returns
    -------
    RunData
    """
    seed = check_count("seed", seed)
    settings = prototype_settings(seed=seed)

    def compute() -> RunData:
        out: list = []
        res = run_experiment(scenario, settings, duration=duration, controller_out=out)
        hist = out[0].history()
        return RunData(scenario, seed, float(settings.update_period), np.asarray(res.t), hist["measured"],
                       np.asarray(res.u), np.asarray(res.x))

    key = {"scenario": scenario, "settings": settings, "duration": duration}
    return cached(f"{_NAMESPACE}-run", key, compute, version=_version())


# --------------------------------------------------------------------------- regressors and fit
def _unit_plants(params) -> list[Plant]:
    return [Plant(params, generalised_force=FrictionForce(ViscousFriction(*e, r_r=_ROLLER_RADIUS), params))
            for e in np.eye(len(DAMPING_TERMS))]


def _rk4(f, x, u, period: float, substeps: int = RK4_SUBSTEPS) -> np.ndarray:
    h = period / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def damping_regressors(data: RunData, params=TABLE_I) -> tuple[np.ndarray, np.ndarray]:
    """The weighted regression ``y ~ Phi theta`` of one run (module docstring, "Regressors").

    Parameters
    ----------
    data : RunData
    params : RobotParams
        Parameters of the frictionless model the damping is added to (Table I).

    Returns
    -------
    y : (4 (N - 1),) ndarray
        ``(v_{k+1} - v_hat_{k+1}) / sigma`` for every interval, rows ``[v_x, v_y, phi', theta_p']``.
    Phi : (4 (N - 1), 3) ndarray
        ``T g_j(x_bar_k) / sigma``, columns in the order of :data:`DAMPING_TERMS`.
    """
    base = Plant(params)
    units = _unit_plants(params)
    x, u, T = np.asarray(data.measured), np.asarray(data.u), float(data.period)
    ys, rows = [], []
    for k in range(len(x) - 1):
        pred = _rk4(base, x[k], u[k], T)
        ys.append((x[k + 1, _VELOCITIES] - pred[_VELOCITIES]) * _WEIGHTS)
        mid = 0.5 * (x[k] + x[k + 1])
        f0 = base(mid, u[k])[_VELOCITIES]
        rows.append(np.column_stack([(p(mid, u[k])[_VELOCITIES] - f0) * T * _WEIGHTS for p in units]))
    return np.concatenate(ys), np.vstack(rows)


@dataclass(frozen=True)
class DampingFit:
    """The identified damping and how well it explains the training data.

    Attributes
    ----------
    coefficients : dict
        ``{"k_vw", "K_rw", "k_vr"}`` (NNLS), N m s/rad.
    unconstrained : dict
        The same from unconstrained least squares.
    r_r : float
        Roller radius used, m.
    rms_before, rms_after : float
        Weighted RMS of the residual ``y`` without damping and with the fitted damping
        (1 = the velocity-measurement noise of one sample).
    explained : float
        Fraction of ``|y|^2`` the fit explains.
    n_samples : int
        Rows of the regression.
    runs : tuple
        ``(scenario, seed)`` of the training runs.
    """

    coefficients: dict
    unconstrained: dict
    r_r: float
    rms_before: float
    rms_after: float
    explained: float
    n_samples: int
    runs: tuple

    @property
    def friction(self) -> ViscousFriction:
        """The fitted damping as a :class:`cmdlib.model.ViscousFriction`."""
        return ViscousFriction(**self.coefficients, r_r=self.r_r)

    def model(self, name: str = "table_i_identified") -> Model:
        """Table I with the fitted damping: the friction-aware prediction model."""
        return Model(name, TABLE_I, self.friction)


def fit_damping(runs: Sequence[RunData], params=TABLE_I) -> DampingFit:
    """NNLS fit of the three damping coefficients over the regressions of ``runs``.

    Parameters
    ----------
    runs : sequence of RunData
    params : RobotParams
        Frictionless model the damping is added to.

    Returns
    -------
    DampingFit
    """
    if not runs:
        raise ValueError("runs must hold at least one RunData")
    parts = [damping_regressors(r, params) for r in runs]
    y = np.concatenate([p[0] for p in parts])
    Phi = np.vstack([p[1] for p in parts])
    theta, _ = nnls(Phi, y)
    free, *_ = np.linalg.lstsq(Phi, y, rcond=None)
    resid = y - Phi @ theta
    names = tuple(DAMPING_TERMS)
    return DampingFit(coefficients={n: float(v) for n, v in zip(names, theta)},
                      unconstrained={n: float(v) for n, v in zip(names, free)}, r_r=float(_ROLLER_RADIUS),
                      rms_before=float(np.sqrt(np.mean(y ** 2))), rms_after=float(np.sqrt(np.mean(resid ** 2))),
                      explained=float(1.0 - resid @ resid / (y @ y)), n_samples=int(y.size),
                      runs=tuple((r.scenario, r.seed) for r in runs))


def prediction_errors(data: RunData, model: Model, *, horizon: int = 1) -> dict:
    """Weighted RMS error of ``model``'s velocity prediction ``horizon`` intervals ahead on a run.

    From every ``horizon``-th measured state the model's plant is integrated with the recorded
    torques (open loop) and compared with the measured velocities ``horizon`` intervals later.

    Parameters
    ----------
    data : RunData
    model : Model
    horizon : int
        Intervals ahead, >= 1.

    Returns
    -------
    dict
        ``rms`` (all four velocities, weighted by the noise as in the fit) and the plain RMS
        error of each velocity (``v_x`` m/s, ``v_y`` m/s, ``phi_dot`` rad/s, ``theta_p_dot`` rad/s).
    """
    horizon = check_count("horizon", horizon, 1)
    f = model.plant()
    x, u, T = np.asarray(data.measured), np.asarray(data.u), float(data.period)
    errs = []
    for k in range(0, len(x) - horizon, horizon):
        xp = x[k]
        for j in range(horizon):
            xp = _rk4(f, xp, u[k + j], T)
        errs.append(x[k + horizon, _VELOCITIES] - xp[_VELOCITIES])
    E = np.array(errs)
    out = {"rms": float(np.sqrt(np.mean((E * _WEIGHTS) ** 2)))}
    out.update({n: float(v) for n, v in zip(("v_x", "v_y", "phi_dot", "theta_p_dot"), np.sqrt(np.mean(E ** 2, 0)))})
    return out


# --------------------------------------------------------------------------- the study
@dataclass(frozen=True)
class IdentificationStudy:
    """The fit on :data:`TRAINING_RUNS` and its validation on :data:`VALIDATION_RUNS`.

    Attributes
    ----------
    fit : DampingFit
    validation : list of dict
        Per held-out run and horizon: ``run``, ``horizon (intervals)``, ``Table I`` and
        ``identified`` (weighted RMS, :func:`prediction_errors`) and the per-velocity errors.
    true_friction : Friction
        The stand-in's friction the data came from (for comparison only; the fit never sees it).
    """

    fit: DampingFit
    validation: list
    true_friction: Friction

    @property
    def model(self) -> Model:
        """Table I with the identified damping."""
        return self.fit.model()

    def improves(self) -> bool:
        """Whether the identified model predicts every held-out run better than Table I alone."""
        return all(r["identified"] < r["Table I"] for r in self.validation)


def identification_study(training: Sequence = TRAINING_RUNS, validation: Sequence = VALIDATION_RUNS, *,
                         duration: float | None = None, horizons: Sequence[int] = (1, PREDICTION_HORIZON)
                         ) -> IdentificationStudy:
    """Collect the runs, fit the damping and validate it on held-out runs (cached on disk).

    Parameters
    ----------
    training, validation : sequence of (scenario, seed)
    duration : float, optional
        Length of every run, s (default each scenario's).
    horizons : sequence of int
        Prediction horizons of the validation, intervals.

    Returns
    -------
    IdentificationStudy
    """
    training, validation = tuple(map(tuple, training)), tuple(map(tuple, validation))
    horizons = tuple(check_count("horizon", h, 1) for h in horizons)

    def compute() -> IdentificationStudy:
        fit = fit_damping([collect_run(s, seed, duration=duration) for s, seed in training])
        ident = fit.model()
        rows = []
        for s, seed in validation:
            data = collect_run(s, seed, duration=duration)
            for h in horizons:
                base, new = prediction_errors(data, TABLE_I_MODEL, horizon=h), prediction_errors(data, ident, horizon=h)
                rows.append({"run": f"{s} (seed {seed})", "horizon (intervals)": h, "Table I": base["rms"],
                             "identified": new["rms"],
                             **{f"{n} error, Table I / identified": (base[n], new[n])
                                for n in ("v_x", "v_y", "phi_dot", "theta_p_dot")}})
        return IdentificationStudy(fit, rows, prototype_settings().friction)

    key = {"training": training, "validation": validation, "duration": duration, "horizons": horizons}
    return cached(f"{_NAMESPACE}-study", key, compute, version=_version())


def identified_model(**kwargs) -> Model:
    """Table I with the damping of :func:`identification_study` (its arguments), a :class:`cmdlib.model.Model`."""
    return identification_study(**kwargs).model


def fit_rows(study: IdentificationStudy) -> list[dict]:
    """The identified coefficients beside the unconstrained fit, as table rows.

    Returns
    -------
    list of dict
        Keys ``coefficient``, ``damps``, ``NNLS``, ``unconstrained least squares``.
    """
    return [{"coefficient": n, "damps": DAMPING_TERMS[n], "NNLS": study.fit.coefficients[n],
             "unconstrained least squares": study.fit.unconstrained[n]} for n in DAMPING_TERMS]


def validation_rows(study: IdentificationStudy) -> list[dict]:
    """The validation rows of ``study`` with the error ratio, for :func:`cmdlib.report.markdown_table`."""
    return [{"run": r["run"], "horizon (intervals)": r["horizon (intervals)"], "RMS, Table I": r["Table I"],
             "RMS, identified": r["identified"], "ratio": r["identified"] / r["Table I"]} for r in study.validation]


# --------------------------------------------------------------------------- Fig 14: four controllers
def _fig14_controller(variant: str, model: Model, settings: ExperimentSettings, cs, margin: float,
                      time_constant: float):
    """(controller, design torque limit) of one variant of :func:`fig14_run`."""
    observer = variant in ("observer", "both")
    pred = model if variant in ("friction-aware prediction", "both") else TABLE_I_MODEL
    design = offset_free_design(cs, margin=margin, params=pred) if observer else design_controller(cs, pred)
    ctrl = DualModeMPC(design)
    if observer:
        A_obs, B_obs = pred.discretise(settings.update_period)
        ctrl = OffsetFreeMPC(ctrl, A_obs=A_obs, B_obs=B_obs, gain=observer_gain(time_constant, settings.update_period),
                             margin=margin, delay_samples=settings.delay_samples)
    return ctrl, design.settings.limits.torque


def fig14_run(variant: str, model: Model, *, settings: ExperimentSettings | None = None, duration: float = 14.0,
              margin: float = 0.02, time_constant: float = 10.0) -> dict:
    """One controller on the x step of Fig 14 on the experiment-like plant (cached on disk).

    Parameters
    ----------
    variant : str
        One of :data:`FIG14_VARIANTS`: the paper's MPC on Table I ("plain MPC"); the
        input-disturbance observer on the design tightened by ``margin`` ("observer",
        :func:`cmdlib.controller.offset_free_design`); the MPC designed on ``model``
        ("friction-aware prediction"); the observer on ``model``'s tightened design ("both").
    model : Model
        The friction-aware prediction model (e.g. :func:`identified_model`).
    settings : ExperimentSettings, optional
        Default :func:`cmdlib.analysis.experiment.prototype_settings`.
    duration : float
        Run length, s.
    margin : float
        Torque margin of the observer variants, N m.
    time_constant : float
        Observer error time constant, s.

    Returns
    -------
    dict
        ``t``, ``error`` (x - r_x, m), ``max_abs_u`` (per instant, N m), ``design_torque`` (the
        design's limit, N m), ``torque_limit`` (the plant's, N m), ``step_time`` (s), ``variant``.
    """
    if variant not in FIG14_VARIANTS:
        raise ValueError(f"variant must be one of {FIG14_VARIANTS}, got {variant!r}")
    es = prototype_settings() if settings is None else settings
    duration, margin, time_constant = (check_pos(n, v) for n, v in (("duration", duration), ("margin", margin),
                                                                       ("time_constant", time_constant)))

    def compute() -> dict:
        cs = scenario_settings("step-x")
        ctrl, design_torque = _fig14_controller(variant, model, es, cs, margin, time_constant)
        res = run_experiment("step-x", es, duration=duration, controller=ctrl)
        return {"variant": variant, "t": np.asarray(res.t), "error": res.x[:, 0] - res.ref[:, 0],
                "max_abs_u": np.abs(res.u).max(axis=1), "design_torque": float(design_torque),
                "torque_limit": float(cs.limits.torque), "step_time": float(SCENARIO["step_time"])}

    key = {"variant": variant, "model": model, "settings": es, "duration": duration, "margin": margin,
           "time_constant": time_constant}
    return cached(f"{_NAMESPACE}-fig14", key, compute, version=_version())


def fig14_comparison(model: Model | None = None, **kwargs) -> dict:
    """:func:`fig14_run` of every variant of :data:`FIG14_VARIANTS` (``model`` default :func:`identified_model`)."""
    model = identified_model() if model is None else model
    return {v: fig14_run(v, model, **kwargs) for v in FIG14_VARIANTS}


def settling_time(run: dict, *, band: float = 2e-3) -> float | None:
    """Time after the step until ``|x - r_x|`` stays within ``band`` (m) to the end of the run; None if never."""
    band = check_pos("band", band)
    t, e = np.asarray(run["t"]), np.abs(np.asarray(run["error"]))
    outside = np.nonzero(e > band)[0]
    if outside.size == 0:
        return 0.0
    if outside[-1] == len(e) - 1:
        return None
    return float(t[outside[-1] + 1] - run["step_time"])


def fig14_rows(runs: dict, *, after: Sequence[float] = (4.0, 8.0, 12.0), band: float = 2e-3) -> list[dict]:
    """The offsets after the step, the settling time and the torques of :func:`fig14_comparison`, in mm.

    Parameters
    ----------
    runs : dict
        variant -> :func:`fig14_run` result.
    after : sequence of float
        Times after the step at which the offset ``x - r_x`` is read, s.
    band : float
        Settling band of :func:`settling_time`, m.

    Returns
    -------
    list of dict
        Keys ``controller``, ``offset <a> s after the step (mm)`` per ``a``, ``settling time
        (s, <band> mm band)`` (None: not settled), ``design torque limit (N m)``, ``max |tau| (N m)``
        and ``within 0.1 N m`` (the plant's limit held).
    """
    rows = []
    for name, run in runs.items():
        t, e = np.asarray(run["t"]), np.asarray(run["error"])
        row = {"controller": name}
        for a in after:
            k = int(np.searchsorted(t, run["step_time"] + a - 1e-9))
            row[f"offset {a:g} s after the step (mm)"] = 1e3 * float(e[min(k, len(e) - 1)])
        row[f"settling time (s, {band * 1e3:g} mm band)"] = settling_time(run, band=band)
        peak = float(np.max(run["max_abs_u"]))
        row.update({"design torque limit (N m)": run["design_torque"], "max |tau| (N m)": peak,
                    "within the limit": peak <= run["torque_limit"] + 1e-9})
        rows.append(row)
    return rows
