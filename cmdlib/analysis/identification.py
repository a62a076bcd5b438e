r"""Friction in the prediction model (Section V's second remedy): a damping identified from data.

The three viscous terms of :class:`cmdlib.model.ViscousFriction` (axles, wheel-ground, rollers)
are fitted to closed-loop runs of the experiment-like plant (:mod:`cmdlib.analysis.experiment`)
by non-negative least squares on the one-interval equation error of the velocities
(:func:`damping_regressors`: the frictionless Table I plant integrated over the loop period from
the measured state with the applied torque, by :func:`cmdlib.model.simulate_open_loop` with RK4,
against the velocity rates each unit coefficient adds, rows weighted by the measurement noise),
and validated by the prediction error on held-out runs (:func:`prediction_errors`).
:func:`cmdlib.analysis.fig14.fig14_comparison` runs a controller designed on the result; the
chapter is ``09_attribution``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from cmdlib import closedloop
from cmdlib.cache import cached, code_version
from cmdlib.model import TABLE_I_MODEL, CoulombFriction, Model, ViscousFriction, plant, simulate_open_loop
from cmdlib.params import TABLE_I
from cmdlib.validate import check_count

from . import experiment as experiment_module
from . import uncertainty as uncertainty_module
from .experiment import prototype_settings, run_experiment
from .uncertainty import PROTOTYPE_NOISE_STD

__all__ = ["DAMPING_TERMS", "TRAINING_RUNS", "VALIDATION_RUNS", "RK4_SUBSTEPS", "PREDICTION_HORIZON", "RunData",
           "collect_run", "damping_regressors", "DampingFit", "fit_damping", "prediction_errors",
           "IdentificationStudy", "identification_study", "identified_model", "fit_rows", "validation_rows"]

#: The coefficients identified, with what each damps (fields of :class:`cmdlib.model.ViscousFriction`).
DAMPING_TERMS = {"k_vw": "axles: theta_i' - theta_p' (N m s/rad)",
                 "K_rw": "wheel-ground: theta_i' (v_x, v_y, phi') (N m s/rad)",
                 "k_vr": "rollers: v_x, along the axle (N m s/rad)"}
#: Runs the fit uses: (scenario, noise seed) on :func:`cmdlib.analysis.experiment.prototype_settings`.
TRAINING_RUNS = (("step-y", 11), ("step-phi", 12), ("figure8", 13))
#: Held-out runs of the validation (other scenarios, other seeds; "step-x" is Fig 14).
VALIDATION_RUNS = (("step-x", 21), ("disturbance-vy", 22))
#: RK4 substeps per loop interval of the prediction.
RK4_SUBSTEPS = 4
#: Intervals of the open-loop prediction of the validation (0.1 s at the 10 ms loop).
PREDICTION_HORIZON = 10

_NAMESPACE = "identification"
_VELOCITIES = slice(4, 8)
_WEIGHTS = 1.0 / np.asarray(PROTOTYPE_NOISE_STD)[_VELOCITIES]
_ROLLER_RADIUS = CoulombFriction().roller_radius      # only scales k_vr: the stand-in's


def _version() -> str:
    return code_version(sys.modules[__name__], closedloop, experiment_module, uncertainty_module)


@dataclass(frozen=True)
class RunData:
    """One closed-loop run of the experiment-like plant as the identification sees it: the
    measured states (N, 8) the controller was given, the torques ``u`` (N, 4) applied over
    ``[t_k, t_{k+1})`` and the plant's ``true`` states (N, 8), at the loop ``period`` (s)."""

    scenario: str
    seed: int          # noise seed of prototype_settings
    period: float
    t: np.ndarray
    measured: np.ndarray
    u: np.ndarray
    true: np.ndarray


def collect_run(scenario: str, seed: int, *, duration: float | None = None) -> RunData:
    """A run of ``scenario`` on the prototype stand-in with noise seed ``seed``, ``duration`` s (default the
    scenario's), cached on disk."""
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


def _predict(f, x, u, period: float) -> np.ndarray:
    """``x`` integrated over ``period`` with the constant torque ``u`` (RK4, :data:`RK4_SUBSTEPS`)."""
    return simulate_open_loop(x, u, period, plant=f, t_eval=(0.0, period), substeps=RK4_SUBSTEPS)[1][-1]


def damping_regressors(data: RunData, params=TABLE_I) -> tuple[np.ndarray, np.ndarray]:
    """The weighted regression ``y ~ Phi theta`` of one run.

    For interval ``k`` (period ``T``): ``y_k = (v_{k+1} - v_hat_{k+1}) / sigma`` with ``v_hat`` the
    velocities of ``params`` (frictionless, Table I) integrated from the measured ``x_k`` with ``u_k``,
    and row ``T g_j(x_bar_k) / sigma`` with ``g_j`` the velocity rates that the unit coefficient ``j``
    adds at ``x_bar_k = (x_k + x_{k+1}) / 2`` (first order in ``T``).  Returns ``y`` (4 (N - 1),),
    rows ``[v_x, v_y, phi', theta_p']`` per interval, and ``Phi`` (4 (N - 1), 3), columns in the
    order of :data:`DAMPING_TERMS`.
    """
    base = plant(params)
    units = [plant(params, friction=ViscousFriction(*e, r_r=_ROLLER_RADIUS)) for e in np.eye(len(DAMPING_TERMS))]
    x, u, T = np.asarray(data.measured), np.asarray(data.u), float(data.period)
    ys, rows = [], []
    for k in range(len(x) - 1):
        pred = _predict(base, x[k], u[k], T)
        ys.append((x[k + 1, _VELOCITIES] - pred[_VELOCITIES]) * _WEIGHTS)
        mid = 0.5 * (x[k] + x[k + 1])
        f0 = base(mid, u[k])[_VELOCITIES]
        rows.append(np.column_stack([(p(mid, u[k])[_VELOCITIES] - f0) * T * _WEIGHTS for p in units]))
    return np.concatenate(ys), np.vstack(rows)


@dataclass(frozen=True)
class DampingFit:
    """The identified damping (``{"k_vw", "K_rw", "k_vr"}``, N m s/rad) and how well it explains the data."""

    coefficients: dict          # NNLS
    unconstrained: dict         # unconstrained least squares
    r_r: float                  # roller radius used, m
    rms_before: float           # weighted RMS of y without damping (1 = the noise of one sample)
    rms_after: float            # ... and of the residual with the fitted damping
    explained: float            # fraction of |y|^2 explained
    n_samples: int
    runs: tuple                 # (scenario, seed) of the training runs

    @property
    def friction(self) -> ViscousFriction:
        """The fitted damping as a :class:`cmdlib.model.ViscousFriction`."""
        return ViscousFriction(**self.coefficients, r_r=self.r_r)

    def model(self, name: str = "table_i_identified") -> Model:
        """Table I with the fitted damping: the friction-aware prediction model."""
        return Model(name, TABLE_I, self.friction)


def fit_damping(runs: Sequence[RunData], params=TABLE_I) -> DampingFit:
    """NNLS fit of the three damping coefficients over the regressions of ``runs`` (RunData);
    ValueError for none."""
    if not runs:
        raise ValueError("runs must hold at least one RunData")
    ys, Phis = zip(*(damping_regressors(r, params) for r in runs))
    y, Phi = np.concatenate(ys), np.vstack(Phis)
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
    """Weighted RMS error of ``model``'s velocity prediction ``horizon`` (>= 1) intervals ahead on a run.

    From every ``horizon``-th measured state the model's plant is integrated with the recorded
    torques and compared with the measured velocities ``horizon`` intervals later.  Returns ``rms`` (the
    four velocities, weighted as in the fit) and the plain RMS error of each velocity (``v_x``, ``v_y``
    m/s, ``phi_dot``, ``theta_p_dot`` rad/s).
    """
    horizon = check_count("horizon", horizon, 1)
    f = model.plant()
    x, u, T = np.asarray(data.measured), np.asarray(data.u), float(data.period)
    errs = []
    for k in range(0, len(x) - horizon, horizon):
        xp = x[k]
        for j in range(horizon):
            xp = _predict(f, xp, u[k + j], T)
        errs.append(x[k + horizon, _VELOCITIES] - xp[_VELOCITIES])
    E = np.array(errs)
    out = {"rms": float(np.sqrt(np.mean((E * _WEIGHTS) ** 2)))}
    out.update({n: float(v) for n, v in zip(("v_x", "v_y", "phi_dot", "theta_p_dot"), np.sqrt(np.mean(E ** 2, 0)))})
    return out


@dataclass(frozen=True)
class IdentificationStudy:
    """The fit on :data:`TRAINING_RUNS` and its validation on :data:`VALIDATION_RUNS`.

    ``validation`` has one dict per held-out run and horizon (``run``, ``horizon (intervals)``,
    the weighted RMS of ``Table I`` and ``identified``, the per-velocity errors).
    """

    fit: DampingFit
    validation: list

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
    """Collect the runs, fit the damping on ``training`` and validate it on ``validation`` (each a sequence
    of (scenario, seed)) at the prediction ``horizons`` (intervals); runs of ``duration`` s (default each
    scenario's); cached on disk."""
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
                             "identified": new["rms"], **{f"{n} error, Table I / identified": (base[n], new[n])
                                for n in ("v_x", "v_y", "phi_dot", "theta_p_dot")}})
        return IdentificationStudy(fit, rows)

    key = {"training": training, "validation": validation, "duration": duration, "horizons": horizons}
    return cached(f"{_NAMESPACE}-study", key, compute, version=_version())


def identified_model(**kwargs) -> Model:
    """Table I with the damping of :func:`identification_study` (its arguments), a :class:`cmdlib.model.Model`."""
    return identification_study(**kwargs).model


def fit_rows(study: IdentificationStudy) -> list[dict]:
    """The identified coefficients beside the unconstrained fit: ``coefficient``, ``damps``, ``NNLS``,
    ``unconstrained least squares``."""
    return [{"coefficient": n, "damps": DAMPING_TERMS[n], "NNLS": study.fit.coefficients[n],
             "unconstrained least squares": study.fit.unconstrained[n]} for n in DAMPING_TERMS]


def validation_rows(study: IdentificationStudy) -> list[dict]:
    """The validation rows of ``study`` with the error ratio, for :func:`cmdlib.report.markdown_table`."""
    return [{"run": r["run"], "horizon (intervals)": r["horizon (intervals)"], "RMS, Table I": r["Table I"],
             "RMS, identified": r["identified"], "ratio": r["identified"] / r["Table I"]} for r in study.validation]
