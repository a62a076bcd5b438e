r"""Section V without the robot: the experiment-like plant and its measurement chain (Figs 12-15).

On the prototype the state is a noisy estimate, the input is updated every 10 ms while the
controller is designed at :math:`T_s = 35` ms (the preview still advances in 35 ms samples), and
roller friction leaves a steady x error (Fig. 14). Each effect is a field of
:class:`ExperimentSettings`, off by default (``ExperimentSettings()`` reproduces
:func:`cmdlib.closedloop.run_scenario` exactly) and seeded when random; :func:`prototype_settings`
is the stand-in for Figs 12-15. Mismatch and noise: :mod:`cmdlib.analysis.uncertainty`; the
Fig. 14 studies: :mod:`cmdlib.analysis.fig14`; robustness: :mod:`cmdlib.analysis.montecarlo`;
the chapter is ``05_experiment``.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
from dataclasses import dataclass, field

import numpy as np

from cmdlib.closedloop import get_scenario, input_violation, run_scenario, scenario_settings, simulate
from cmdlib.closedloop.metrics import longest_run
from cmdlib.controller import DualModeMPC, design_controller
from cmdlib.model import STATE_NAMES, CoulombFriction, FrictionForce, Plant
from cmdlib.paper import SCENARIO
from cmdlib.params import RobotParams
from cmdlib.report import to_jsonable
from cmdlib.validate import check_count, check_pos

from .uncertainty import PROTOTYPE_NOISE_STD, MeasurementNoise, ParameterMismatch

__all__ = ["FIGURE_SCENARIOS", "ExperimentSettings", "prototype_settings", "settings_rows", "ExperimentPlant",
           "RobotFell", "ExperimentController", "design_for", "run_experiment", "figure_runs", "steady_state_offset",
           "settling_time", "saturation_time", "tracking_lag", "comparison_rows"]

#: Scenario of each experimental figure of Section V.
FIGURE_SCENARIOS = {12: "step-y", 13: "disturbance-vy", 14: "step-x", 15: "figure8"}


@dataclass(frozen=True)
class ExperimentSettings:
    """Every effect of the experiment-like plant; the defaults switch all of them off.

    ``delay_samples`` (>= 0): the input computed at instant k is applied over
    ``[t_{k+d}, t_{k+d+1})``, zero torque before the first one. ``update_period``: the loop
    period, s (``None``: the controller's ``T_s``, as in Section IV; the prototype: 0.01).
    ``ValueError`` for wrong types, a negative delay or a non-positive update period.
    """

    mismatch: ParameterMismatch = field(default_factory=ParameterMismatch)   # plant vs the controller's Table I
    noise: MeasurementNoise = field(default_factory=MeasurementNoise)        # on the measured state
    friction: CoulombFriction | None = None                                  # None: frictionless (Section II)
    delay_samples: int = 0
    update_period: float | None = None

    def __post_init__(self):
        if not isinstance(self.mismatch, ParameterMismatch):
            raise ValueError(f"mismatch must be a ParameterMismatch, got {self.mismatch!r}")
        if not isinstance(self.noise, MeasurementNoise):
            raise ValueError(f"noise must be a MeasurementNoise, got {self.noise!r}")
        if self.friction is not None and not isinstance(self.friction, CoulombFriction):
            raise ValueError(f"friction must be a CoulombFriction or None, got {self.friction!r}")
        object.__setattr__(self, "delay_samples", check_count("delay_samples", self.delay_samples))
        if self.update_period is not None:
            object.__setattr__(self, "update_period", check_pos("update_period", self.update_period))

    def plant_params(self) -> RobotParams:
        """Plant parameters: Table I with :attr:`mismatch` applied."""
        return self.mismatch.apply(RobotParams())


def prototype_settings(*, seed: int = 0, friction: CoulombFriction | None = None, noise_scale: float = 1.0,
                       mismatch: ParameterMismatch | None = None) -> ExperimentSettings:
    """The stand-in for the paper's prototype (Section V) used for Figs 12-15.

    :class:`cmdlib.model.CoulombFriction` defaults (or ``friction``), noise
    :data:`PROTOTYPE_NOISE_STD` seeded by ``seed`` and scaled by ``noise_scale``, one sample of
    computation delay, a 10 ms update (:data:`cmdlib.paper.SCENARIO` ``experiment_period``) of
    the 35 ms controller, Table I plant (or ``mismatch``).
    """
    return ExperimentSettings(mismatch=ParameterMismatch() if mismatch is None else mismatch,
                              noise=MeasurementNoise(PROTOTYPE_NOISE_STD, seed=seed).scaled(noise_scale),
                              friction=CoulombFriction() if friction is None else friction, delay_samples=1,
                              update_period=SCENARIO["experiment_period"])


def settings_rows(settings: ExperimentSettings) -> list:
    """The effects of ``settings`` as rows ``setting``, ``value``: every friction field (if any), the
    noise standard deviation of each state, ``delay_samples`` and the update period (s)."""
    rows = []
    if settings.friction is not None:
        rows += [{"setting": f.name, "value": getattr(settings.friction, f.name)}
                 for f in dataclasses.fields(settings.friction)]
    rows += [{"setting": f"noise std {n}", "value": v} for n, v in zip(STATE_NAMES, settings.noise.std)]
    rows += [{"setting": "delay_samples", "value": settings.delay_samples},
             {"setting": "update_period (s)", "value": settings.update_period}]
    return rows


class ExperimentPlant(Plant):
    """The plant (11) of the experiment: :class:`cmdlib.model.Plant` with ``params`` (Table I when
    omitted) and ``friction`` (``None`` or all zero: exactly the frictionless plant)."""

    def __init__(self, params: RobotParams | None = None, friction: CoulombFriction | None = None):
        params = RobotParams() if params is None else params
        force = None if friction is None or friction.is_zero else FrictionForce(friction, params)
        super().__init__(params, generalised_force=force)
        self.friction = friction


class RobotFell(RuntimeError):
    """Raised by :class:`ExperimentController` when ``|theta_p|`` (``theta_p``, rad) passes its
    ``fall_angle`` at loop instant ``step``."""

    def __init__(self, step: int, theta_p: float, fall_angle: float):
        super().__init__(f"|theta_p| = {abs(theta_p):.3g} rad passed the fall angle {fall_angle:g} rad at step {step}")
        self.step = int(step)
        self.theta_p = float(theta_p)


class ExperimentController:
    """A controller seen through the measurement chain: noisy state in, delayed input out.

    ``controller``: a DualModeMPC or any object with ``design``, ``reset()`` and ``step(x,
    r_preview)`` returning a dataclass with a ``u`` field; ``noise`` is added to the state before
    every step (none by default); with ``delay_samples`` d the input applied at instant k is the one
    computed at k - d (zero torque before the first), the other fields of the returned step describe
    the computation made at k; a true ``|theta_p|`` above ``fall_angle`` raises :class:`RobotFell`
    (the model has no floor).
    """

    def __init__(self, controller, *, noise: MeasurementNoise | None = None, delay_samples: int = 0,
                 fall_angle: float | None = None):
        self.controller = controller
        self.fall_angle = None if fall_angle is None else check_pos("fall_angle", fall_angle)
        self.noise = MeasurementNoise() if noise is None else noise
        self.delay_samples = check_count("delay_samples", delay_samples)
        self._std = np.asarray(self.noise.std, dtype=float)
        self.reset()

    @property
    def design(self):
        """The wrapped controller's design."""
        return self.controller.design

    @property
    def backend(self):
        """The wrapped controller's QP backend name (``None`` if it has none)."""
        return getattr(self.controller, "backend", None)

    def reset(self) -> None:
        """Reset the controller, restart the noise stream and empty the delay line."""
        self.controller.reset()
        self._rng = self.noise.rng()
        self._queue = collections.deque(np.zeros(4) for _ in range(self.delay_samples))
        self._measured, self._true, self._applied, self._success = [], [], [], []

    @property
    def measured(self) -> np.ndarray:
        """(N, 8) measured states since the last reset."""
        return np.array(self._measured).reshape(-1, 8)

    def history(self) -> dict:
        """What the wrapper saw since the last reset (also after :class:`RobotFell`): ``x`` (k, 8)
        true states (with the one that raised), ``measured``, ``u`` (applied) and ``success``."""
        return {"x": np.array(self._true).reshape(-1, 8), "measured": self.measured,
                "u": np.array(self._applied).reshape(-1, 4), "success": np.array(self._success, dtype=bool)}

    def step(self, x, r_preview):
        """One step on the measured state of the true state ``x`` (8,): the wrapped step's result
        with ``u`` replaced by the (delayed) input applied now."""
        x = np.asarray(x, dtype=float)
        self._true.append(x.copy())
        if self.fall_angle is not None and abs(x[3]) > self.fall_angle:
            raise RobotFell(len(self._true) - 1, float(x[3]), self.fall_angle)
        if not self.noise.is_zero:
            x = x + self._std * self._rng.standard_normal(8)
        self._measured.append(x.copy())
        res = self.controller.step(x, r_preview)
        if self.delay_samples:
            self._queue.append(np.array(res.u, dtype=float))
            res = dataclasses.replace(res, u=self._queue.popleft())
        self._applied.append(np.array(res.u, dtype=float))
        self._success.append(bool(res.success))
        return res


@functools.lru_cache(maxsize=8)
def design_for(settings):
    """:func:`cmdlib.controller.design_controller` of ``settings``, memoised in this process (the runs
    of a study share one design; the MAS is cached on disk anyway)."""
    return design_controller(settings)


def run_experiment(scenario: str, settings: ExperimentSettings | None = None, *, n_c: int | None = None,
                   backend: str = "daqp", design=None, duration: float | None = None,
                   fall_angle: float | None = None, progress: bool = False, controller_out: list | None = None,
                   controller=None):
    """Run a Section IV scenario on the experiment-like plant (Figs 12-15).

    The controller is designed for Table I at ``T_s`` as in :func:`cmdlib.closedloop.run_scenario`;
    the plant, the measurement, the delay and the update period follow ``settings`` (default
    ``ExperimentSettings()``: everything off, the nominal simulation).  ``scenario`` is a name of
    :func:`cmdlib.closedloop.scenario_names` (:data:`FIGURE_SCENARIOS`); ``n_c`` overrides the
    horizon (``n_c = n_r``); ``design`` (for the scenario's settings) is reused; ``duration`` in s;
    ``fall_angle`` stops with :class:`RobotFell` once ``|theta_p|`` exceeds it (default: never);
    ``controller_out`` receives the :class:`ExperimentController` used (its ``history()`` after a
    :class:`RobotFell`); ``controller`` runs instead of ``DualModeMPC(design, backend=backend)`` (e.g.
    an :class:`~cmdlib.controller.OffsetFreeMPC`).

    Returns a SimulationResult, row k at ``t_k = k update_period``, ``x`` the true state, ``u`` the
    applied input, ``settings["experiment"]`` recording ``settings``.  Raises :class:`RobotFell` (only
    with ``fall_angle``) and RuntimeError if the integration fails (:func:`cmdlib.closedloop.simulate`).
    """
    settings = ExperimentSettings() if settings is None else settings
    if not isinstance(settings, ExperimentSettings):
        raise ValueError(f"settings must be an ExperimentSettings, got {type(settings).__name__}")
    sc = get_scenario(scenario)
    cs = scenario_settings(scenario, n_c=n_c)
    if controller is None:
        if design is None:
            design = design_for(cs)
        elif design.settings != cs:
            raise ValueError(f"design was made for other settings than scenario {scenario!r} needs")
        controller = DualModeMPC(design, backend=backend)
    params = settings.plant_params()
    plant = ExperimentPlant(params, settings.friction)
    controller = ExperimentController(controller, noise=settings.noise, delay_samples=settings.delay_samples,
                                      fall_angle=fall_angle)
    if controller_out is not None:
        controller_out.append(controller)
    result = simulate(controller, sc.initial_state(), sc.make_reference(cs.Ts),
                      sc.duration if duration is None else float(duration), plant=plant, params=params,
                      Ts=cs.Ts if settings.update_period is None else settings.update_period, reference_Ts=cs.Ts,
                      progress=progress, name=scenario)
    return dataclasses.replace(result, settings={**result.settings, "experiment": to_jsonable(settings)})


def figure_runs(settings: ExperimentSettings, figures=tuple(FIGURE_SCENARIOS)) -> dict:
    """``{figure: (nominal, experiment)}`` for the keys ``figures`` of :data:`FIGURE_SCENARIOS`:
    :func:`cmdlib.closedloop.run_scenario` of the figure's scenario and :func:`run_experiment` of it
    under ``settings``."""
    for fig in figures:
        if fig not in FIGURE_SCENARIOS:
            raise ValueError(f"figures must be among {sorted(FIGURE_SCENARIOS)}, got {fig!r}")
    return {fig: (run_scenario(FIGURE_SCENARIOS[fig]), run_experiment(FIGURE_SCENARIOS[fig], settings))
            for fig in figures}


def _axis_index(axis: str) -> int:
    if axis not in ("x", "y", "phi"):
        raise ValueError(f"axis must be 'x', 'y' or 'phi', got {axis!r}")
    return ("x", "y", "phi").index(axis)


def steady_state_offset(result, axis: str = "x", *, window: float = 0.5) -> float:
    """Mean tracking error ``C x - r`` along ``axis`` (x, y: m; phi: rad) over the last ``window`` s."""
    i = _axis_index(axis)
    window = check_pos("window", window)
    sel = result.t >= result.t[-1] - window - 1e-12
    return float(np.mean(result.x[sel, i] - result.ref[sel, i]))


def comparison_rows(nominal, experiment, *, lag_axis: str | tuple | None = None) -> list:
    """Measured figures of a nominal run and an experiment-like run, side by side.

    Rows ``quantity``, ``simulation``, ``experiment-like``: max |tau| (N m, applied), the steps whose
    computed input needed the safety clip and its largest excess over the limit before the clip
    (:func:`cmdlib.closedloop.input_violation`, N m), the longest input saturation (s), ``max |x_i| - limit`` of theta_p, v_x, v_y, the x and y offsets over the
    last 0.5 s and RMS errors (m), failed QP solves, and :func:`tracking_lag` (s) along
    ``lag_axis`` ("x", "y" or a tuple of them) if given.
    """
    def violation(name):
        i = STATE_NAMES.index(name)
        return lambda r: float(np.max(np.abs(r.x[:, i]))) - r.settings["output_limits"][name]

    def rms(i):
        return lambda r: float(np.sqrt(np.mean((r.x[:, i] - r.ref[:, i]) ** 2)))

    measures = [
        ("max |tau| (N m)", lambda r: float(np.max(np.abs(r.u)))),
        ("steps that needed the clip", lambda r: float(r.health.n_clipped)),
        ("largest excess over the limit before the clip (N m)", input_violation),
        ("longest input saturation (s)", lambda r: saturation_time(r)["longest_s"]),
        ("theta_p violation (rad)", violation("theta_p")), ("v_x violation (m/s)", violation("v_x")),
        ("v_y violation (m/s)", violation("v_y")), ("x offset, last 0.5 s (m)", lambda r: steady_state_offset(r, "x")),
        ("y offset, last 0.5 s (m)", lambda r: steady_state_offset(r, "y")),
        ("RMS x error (m)", rms(0)), ("RMS y error (m)", rms(1)),
        ("failed QP solves", lambda r: float(np.sum(~r.success)))]
    axes = () if lag_axis is None else (lag_axis,) if isinstance(lag_axis, str) else tuple(lag_axis)
    measures += [(f"{ax} lag behind the reference (s)", functools.partial(tracking_lag, axis=ax)) for ax in axes]
    return [{"quantity": label, "simulation": f(nominal), "experiment-like": f(experiment)} for label, f in measures]


def saturation_time(result, *, tol: float = 1e-9) -> dict:
    """How long the input sits on the torque limit (Fig 14: "saturate the input for a large
    number of timesteps"); saturated: some ``|tau_i| >= limit - tol``.

    Returns ``total_s`` (time with some wheel saturated), ``longest_s`` (longest unbroken stretch),
    ``samples`` (number of saturated instants) and ``longest_samples``.
    """
    lim = result.settings.get("torque_limit")
    if lim is None:
        raise ValueError("result.settings has no torque_limit")
    sat = np.max(np.abs(result.u), axis=1) >= float(lim) - tol
    longest = longest_run(sat)
    Ts = float(result.settings["Ts"])
    return {"total_s": float(sat.sum() * Ts), "longest_s": float(longest * Ts), "samples": int(sat.sum()),
            "longest_samples": int(longest)}


def tracking_lag(result, axis: str = "y", *, max_lag: float = 1.5, resolution: float = 1e-3) -> float:
    """Time lag (s) of the coordinate ``axis`` behind its reference (the figure-of-8 lag of Figs 10 and 15).

    The delay ``d`` in ``[0, max_lag]`` on a grid of ``resolution`` (s) that minimises the mean
    squared difference between ``p(t)`` and the interpolated ``r(t - d)`` over ``t >= max_lag``.
    """
    i = _axis_index(axis)
    max_lag = check_pos("max_lag", max_lag)
    t, p, r = result.t, result.x[:, i], result.ref[:, i]
    sel = t >= max_lag
    if sel.sum() < 2:
        raise ValueError(f"the run ({t[-1]:g} s) is too short for max_lag = {max_lag:g} s")
    lags = np.arange(0.0, max_lag + 0.5 * resolution, check_pos("resolution", resolution))
    cost = [np.mean((p[sel] - np.interp(t[sel] - d, t, r)) ** 2) for d in lags]
    return float(lags[int(np.argmin(cost))])


def settling_time(t, settled) -> float | None:
    """First instant of ``t`` (N,) from which ``settled`` (N,) bool, e.g. ``abs(x - r_x) <= band``, holds at
    every later sample (``t[0]`` if always; ``None`` if the last sample is not settled)."""
    ok = np.asarray(settled, dtype=bool)
    if not ok[-1]:
        return None
    out = np.flatnonzero(~ok)
    return float(np.asarray(t)[0 if out.size == 0 else out[-1] + 1])
