r"""Section V without the robot: the experiment-like plant and its measurement chain (Figs 12-15).

The paper's Section V runs the controller of Section III on the prototype. What differs from
the simulations of Section IV is listed there: state estimates with noise, a control update
"as continuously as execution time allows, with a typical control update rate of 10 ms"
while the controller is designed at :math:`T_s = 35` ms, torque limits held for many samples,
and "static friction in the Mecanum wheel roller bearings" that leaves a steady-state error
in :math:`x` (Fig. 14). No hardware is available, so this module builds the plant and the
measurement chain that stand in for it. Every effect is a field of
:class:`ExperimentSettings`, switchable on its own and seeded:

==========================  ==============================================================
effect                      what it does
==========================  ==============================================================
:class:`ParameterMismatch`  the plant's Table I values scaled by given factors, or drawn
                            uniformly within ``+-percent`` (the controller keeps Table I)
:class:`MeasurementNoise`   white Gaussian noise added to each measured state, seeded
``delay_samples``           the input computed at instant k is applied from instant
                            k + delay (one sample of computation delay in the prototype)
``update_period``           the loop period (10 ms) of a controller designed at T_s = 35 ms
:class:`Friction`           roller-bearing and axle friction, Coulomb (smooth tanh) plus
                            viscous, as generalised forces added to (11)
==========================  ==============================================================

``ExperimentSettings()`` switches everything off and reproduces the nominal simulation of
:func:`cmdlib.closedloop.run_scenario` exactly; :func:`prototype_settings` switches on the
documented defaults used for Figs 12-15. The friction model is described in
:mod:`cmdlib.analysis.friction`, the robustness study in :mod:`cmdlib.analysis.montecarlo`.

Update period and preview
-------------------------
The robot's controller is designed at ``T_s = 35`` ms but updated every 10 ms. Its preview
must still advance in 35 ms reference samples (its prediction model steps 35 ms): the
reference is held between its 35 ms samples, and at loop instant ``t`` the controller gets
the held reference read at ``t + T_s, t + 2 T_s, ...``, i.e. the window of the 35 ms sample
``j = floor(t / T_s)`` that contains ``t`` (``simulate(..., Ts=0.01, reference_Ts=0.035)``).
The safe action of a failed solve shifts the previous plan by one 35 ms step; at a 10 ms
update this shift is too long, which only matters after a failed solve.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
from dataclasses import dataclass, field

import numpy as np

from cmdlib.closedloop import get_scenario, run_scenario, scenario_settings, simulate
from cmdlib.controller import DualModeMPC, design_controller
from cmdlib.model import STATE_NAMES, Plant
from cmdlib.paper import SCENARIO
from cmdlib.params import RobotParams
from cmdlib.report import to_jsonable

from cmdlib.validate import check_count, check_pos
from .friction import Friction, FrictionForce, friction_band
from .uncertainty import PROTOTYPE_NOISE_STD, MeasurementNoise, ParameterMismatch

__all__ = [
    "FIGURE_SCENARIOS",
    "ExperimentSettings",
    "prototype_settings",
    "settings_rows",
    "ExperimentPlant",
    "RobotFell",
    "ExperimentController",
    "design_for",
    "run_experiment",
    "figure_runs",
    "friction_scan",
    "steady_state_offset",
    "saturation_time",
    "tracking_lag",
    "comparison_rows",
]

#: Scenario of each experimental figure of Section V.
FIGURE_SCENARIOS = {12: "step-y", 13: "disturbance-vy", 14: "step-x", 15: "figure8"}


# ---------------------------------------------------------------------------
# Settings, plant and controller wrapper
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ExperimentSettings:
    """Every effect of the experiment-like plant; the defaults switch all of them off.

    Parameters
    ----------
    mismatch : ParameterMismatch
        Plant parameters against the controller's Table I (default: none).
    noise : MeasurementNoise
        Noise on the measured state (default: none).
    friction : Friction or None
        Roller and axle friction (default ``None``: frictionless as in Section II).
    delay_samples : int
        Computation delay in loop samples, ``>= 0``: the input computed at instant k is
        applied over ``[t_{k+d}, t_{k+d+1})``; zero torque is applied before the first one.
    update_period : float or None
        Loop period, s (``None``: the controller's ``T_s``, as in Section IV; the prototype:
        0.01). The preview still advances in ``T_s`` samples (module docstring).

    Raises
    ------
    ValueError
        Wrong types, a negative delay or a non-positive update period.
    """

    mismatch: ParameterMismatch = field(default_factory=ParameterMismatch)
    noise: MeasurementNoise = field(default_factory=MeasurementNoise)
    friction: Friction | None = None
    delay_samples: int = 0
    update_period: float | None = None

    def __post_init__(self):
        if not isinstance(self.mismatch, ParameterMismatch):
            raise ValueError(f"mismatch must be a ParameterMismatch, got {self.mismatch!r}")
        if not isinstance(self.noise, MeasurementNoise):
            raise ValueError(f"noise must be a MeasurementNoise, got {self.noise!r}")
        if self.friction is not None and not isinstance(self.friction, Friction):
            raise ValueError(f"friction must be a Friction or None, got {self.friction!r}")
        object.__setattr__(self, "delay_samples", check_count("delay_samples", self.delay_samples))
        if self.update_period is not None:
            object.__setattr__(self, "update_period", check_pos("update_period", self.update_period))

    def plant_params(self) -> RobotParams:
        """Plant parameters: Table I with :attr:`mismatch` applied.

        Returns
        -------
        RobotParams
        """
        return self.mismatch.apply(RobotParams())


def prototype_settings(*, seed: int = 0, friction: Friction | None = None, noise_scale: float = 1.0,
                       mismatch: ParameterMismatch | None = None) -> ExperimentSettings:
    """The stand-in for the paper's prototype (Section V) used for Figs 12-15.

    Friction :class:`Friction` defaults, noise :data:`PROTOTYPE_NOISE_STD`, one sample of
    computation delay, a 10 ms update (:data:`cmdlib.paper.SCENARIO` ``experiment_period``) of
    the 35 ms controller, Table I plant (no mismatch).

    Parameters
    ----------
    seed : int
        Noise seed.
    friction : Friction, optional
        Replaces the default friction.
    noise_scale : float
        Multiplies every noise standard deviation.
    mismatch : ParameterMismatch, optional
        Plant parameter mismatch (default none).

    Returns
    -------
    ExperimentSettings
    """
    return ExperimentSettings(
        mismatch=ParameterMismatch() if mismatch is None else mismatch,
        noise=MeasurementNoise(PROTOTYPE_NOISE_STD, seed=seed).scaled(noise_scale),
        friction=Friction() if friction is None else friction,
        delay_samples=1,
        update_period=SCENARIO["experiment_period"],
    )


def settings_rows(settings: ExperimentSettings) -> list:
    """The switched-on effects of ``settings`` as table rows.

    Parameters
    ----------
    settings : ExperimentSettings

    Returns
    -------
    list of dict
        Keys ``setting`` and ``value``: every :class:`Friction` field (if there is friction),
        the noise standard deviation of each state, ``delay_samples`` and the update period (s).
    """
    rows = []
    if settings.friction is not None:
        rows += [{"setting": f.name, "value": getattr(settings.friction, f.name)}
                 for f in dataclasses.fields(settings.friction)]
    rows += [{"setting": f"noise std {n}", "value": v} for n, v in zip(STATE_NAMES, settings.noise.std)]
    rows += [{"setting": "delay_samples", "value": settings.delay_samples},
             {"setting": "update_period (s)", "value": settings.update_period}]
    return rows


class ExperimentPlant:
    """The continuous plant of the experiment: (11) with mismatched parameters and friction.

    Parameters
    ----------
    params : RobotParams, optional
        Plant parameters (Table I when omitted).
    friction : Friction, optional
        ``None`` or an all-zero :class:`Friction`: the frictionless model of Section II (the
        right-hand side is then exactly :class:`cmdlib.model.Plant`'s).

    Notes
    -----
    Has ``.rhs(t, x, u)``, so :func:`cmdlib.closedloop.simulate` integrates it like the
    nominal plant.
    """

    def __init__(self, params: RobotParams | None = None, friction: Friction | None = None):
        self.params = RobotParams() if params is None else params
        self.friction = friction
        force = None if friction is None or friction.is_zero else FrictionForce(friction, self.params)
        self.friction_force = force
        self._plant = Plant(self.params, generalised_force=force)

    def __call__(self, x, u) -> np.ndarray:
        """State derivative ``x' = f(x, u)``.

        Parameters
        ----------
        x : (8,) array_like
        u : (4,) array_like

        Returns
        -------
        xdot : (8,) ndarray
        """
        return self._plant(x, u)

    def rhs(self, t, x, u) -> np.ndarray:
        """``f(x, u)`` with an unused time argument.

        Parameters
        ----------
        t : float
        x : (8,) array_like
        u : (4,) array_like

        Returns
        -------
        xdot : (8,) ndarray
        """
        return self._plant(x, u)


class RobotFell(RuntimeError):
    """Raised by :class:`ExperimentController` when ``|theta_p|`` passes its ``fall_angle``.

    Attributes
    ----------
    step : int
        Loop instant at which the fall was detected.
    theta_p : float
        The true lean angle then, rad.
    """

    def __init__(self, step: int, theta_p: float, fall_angle: float):
        super().__init__(f"|theta_p| = {abs(theta_p):.3g} rad passed the fall angle {fall_angle:g} rad at step {step}")
        self.step = int(step)
        self.theta_p = float(theta_p)


class ExperimentController:
    """A controller seen through the measurement chain: noisy state in, delayed input out.

    Parameters
    ----------
    controller : DualModeMPC
        Or any object with ``.design``, ``.reset()`` and ``.step(x, r_preview)`` returning a
        dataclass with a ``u`` field.
    noise : MeasurementNoise, optional
        Added to the state before every step (none by default).
    delay_samples : int
        The input returned at instant k is the one computed at k - d (zero torque before the
        first); the other fields of the returned step describe the computation made at k.
    fall_angle : float, optional
        If given, a true ``|theta_p|`` above it raises :class:`RobotFell` (the model has no
        floor, so a fallen robot's run means nothing and costs a lot to integrate).

    Attributes
    ----------
    measured : (N, 8) ndarray
        The states the controller was given since the last ``reset()``.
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
        self._measured = []
        self._true = []
        self._applied = []
        self._success = []

    @property
    def measured(self) -> np.ndarray:
        """(N, 8) ndarray: measured states since the last reset."""
        return np.array(self._measured).reshape(-1, 8)

    def history(self) -> dict:
        """What the wrapper saw since the last reset (also after :class:`RobotFell`).

        Returns
        -------
        dict
            ``x`` (k, 8) true states (including the one that raised :class:`RobotFell`),
            ``measured``, ``u`` (applied inputs) and ``success`` (QP successes) of the steps
            completed.
        """
        return {"x": np.array(self._true).reshape(-1, 8), "measured": self.measured,
                "u": np.array(self._applied).reshape(-1, 4), "success": np.array(self._success, dtype=bool)}

    def step(self, x, r_preview):
        """One controller step on the measured state, returning the delayed input.

        Parameters
        ----------
        x : (8,) array_like
            True state at this instant.
        r_preview : (n_r + 1, 3) array_like

        Returns
        -------
        StepResult
            The wrapped step's result with ``u`` replaced by the input applied now.
        """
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
    """The controller design of ``settings``, memoised in this process.

    :func:`cmdlib.controller.design_controller` caches the MAS on disk; this keeps the design
    itself, so the runs of a study share one object.

    Parameters
    ----------
    settings : ControllerSettings

    Returns
    -------
    ControllerDesign
    """
    return design_controller(settings)


def run_experiment(scenario: str, settings: ExperimentSettings | None = None, *, n_c: int | None = None,
                   backend: str = "daqp", design=None, duration: float | None = None,
                   fall_angle: float | None = None, progress: bool = False, controller_out: list | None = None,
                   controller=None):
    """Run a Section IV scenario on the experiment-like plant (Figs 12-15).

    The controller is designed for Table I at ``T_s`` exactly as in
    :func:`cmdlib.closedloop.run_scenario`; the plant, the measurement, the delay and the
    update period follow ``settings``.

    Parameters
    ----------
    scenario : str
        A name of :func:`cmdlib.closedloop.scenario_names` ("step-y" for Fig 12,
        "disturbance-vy" Fig 13, "step-x" Fig 14, "figure8" Fig 15).
    settings : ExperimentSettings, optional
        Default ``ExperimentSettings()``: everything off, the nominal simulation.
    n_c : int, optional
        Horizon override (``n_c = n_r``).
    backend : str
        QP backend.
    design : ControllerDesign, optional
        A design for the scenario's settings to reuse.
    duration : float, optional
        Run length, s (default: the scenario's).
    fall_angle : float, optional
        Stop with :class:`RobotFell` once ``|theta_p|`` exceeds it (default: never).
    progress : bool
        tqdm progress bar.
    controller_out : list, optional
        If given, the :class:`ExperimentController` used is appended to it (to read its
        :meth:`~ExperimentController.history` after a :class:`RobotFell`).
    controller : optional
        A controller to run instead of ``DualModeMPC(design, backend=backend)`` (anything with
        ``reset`` and ``step(x, r_preview)``, e.g. an :class:`~cmdlib.controller.OffsetFreeMPC`);
        ``design`` and ``backend`` are then not used.

    Returns
    -------
    SimulationResult
        Row k at ``t_k = k update_period``; ``x`` is the true state, ``u`` the applied
        input; ``settings["experiment"]`` records ``settings``.

    Raises
    ------
    RobotFell
        Only with ``fall_angle``.
    RuntimeError
        If the integration fails (from :func:`cmdlib.closedloop.simulate`).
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
    result = simulate(
        controller,
        sc.initial_state(),
        sc.make_reference(cs.Ts),
        sc.duration if duration is None else float(duration),
        plant=plant,
        params=params,
        Ts=cs.Ts if settings.update_period is None else settings.update_period,
        reference_Ts=cs.Ts,
        progress=progress,
        name=scenario,
    )
    run_settings = dict(result.settings)
    run_settings["experiment"] = to_jsonable(settings)
    return dataclasses.replace(result, settings=run_settings)


def figure_runs(settings: ExperimentSettings, figures=tuple(FIGURE_SCENARIOS)) -> dict:
    """The nominal and the experiment-like run of each experimental figure (Figs 12-15).

    Parameters
    ----------
    settings : ExperimentSettings
        The experiment-like plant (e.g. :func:`prototype_settings`).
    figures : sequence of int
        Keys of :data:`FIGURE_SCENARIOS`.

    Returns
    -------
    dict
        ``{figure: (nominal, experiment)}``: :func:`cmdlib.closedloop.run_scenario` of the
        figure's scenario (Section IV) and :func:`run_experiment` of it under ``settings``.
    """
    for fig in figures:
        if fig not in FIGURE_SCENARIOS:
            raise ValueError(f"figures must be among {sorted(FIGURE_SCENARIOS)}, got {fig!r}")
    return {fig: (run_scenario(FIGURE_SCENARIOS[fig]), run_experiment(FIGURE_SCENARIOS[fig], settings))
            for fig in figures}


def friction_scan(scales, *, scenario: str = "step-x", friction: Friction | None = None,
                  duration: float | None = None) -> list:
    """The x offset a scaled friction leaves, against its friction band (Fig. 14).

    Every run has friction only (35 ms loop, no noise, no delay, Table I plant), so the
    friction is the only effect.

    Parameters
    ----------
    scales : sequence of float
        Factors of :meth:`Friction.scaled` (>= 0).
    scenario : str
        Scenario run (default the x step of Figs 8/14).
    friction : Friction, optional
        The friction scaled (default the :class:`Friction` defaults).
    duration : float, optional
        Run length, s (default the scenario's).

    Returns
    -------
    list of dict
        Per scale: ``friction scale``, ``x offset, last 0.5 s (mm)``
        (:func:`steady_state_offset`), ``friction band (mm)`` (:func:`friction_band`) and
        ``RHS evaluations per interval`` (the integrator's cost of the friction law).
    """
    base = Friction() if friction is None else friction
    design = design_for(scenario_settings(scenario))
    rows = []
    for k in scales:
        fr = base.scaled(k)
        res = run_experiment(scenario, ExperimentSettings(friction=fr), design=design, duration=duration)
        rows.append({"friction scale": k, "x offset, last 0.5 s (mm)": 1e3 * steady_state_offset(res, "x"),
                     "friction band (mm)": 1e3 * friction_band(fr, design),
                     "RHS evaluations per interval": res.timing["rhs_evaluations"] / res.n_samples})
    return rows


def steady_state_offset(result, axis: str = "x", *, window: float = 0.5) -> float:
    """Mean tracking error ``C x - r`` along ``axis`` over the last ``window`` seconds.

    Parameters
    ----------
    result : SimulationResult
    axis : {"x", "y", "phi"}
    window : float
        Averaging window at the end of the run, s (> 0).

    Returns
    -------
    float
        m (x, y) or rad (phi); negative = short of the reference for a positive step.
    """
    i = {"x": 0, "y": 1, "phi": 2}.get(axis)
    if i is None:
        raise ValueError(f"axis must be 'x', 'y' or 'phi', got {axis!r}")
    window = check_pos("window", window)
    sel = result.t >= result.t[-1] - window - 1e-12
    return float(np.mean(result.x[sel, i] - result.ref[sel, i]))


def comparison_rows(nominal, experiment, *, lag_axis: str | tuple | None = None) -> list:
    """Measured figures of a nominal run and an experiment-like run, side by side.

    Parameters
    ----------
    nominal, experiment : SimulationResult
    lag_axis : {"x", "y"} or tuple of them, optional
        Also report :func:`tracking_lag` along these axes (the figure-of-8).

    Returns
    -------
    list of dict
        Keys ``quantity``, ``simulation`` (``nominal``'s value) and ``experiment-like``:
        max |tau| (N m), longest unbroken input saturation (s), output violations
        ``max |x_i| - limit`` (theta_p, v_x, v_y), the x and y offsets over the last 0.5 s
        (m), the RMS x and y tracking errors (m), failed QP solves, and the lags (s) if asked.
    """
    def violation(name):
        i = STATE_NAMES.index(name)
        return lambda r: float(np.max(np.abs(r.x[:, i]))) - r.settings["output_limits"][name]

    def rms(i):
        return lambda r: float(np.sqrt(np.mean((r.x[:, i] - r.ref[:, i]) ** 2)))

    measures = [
        ("max |tau| (N m)", lambda r: float(np.max(np.abs(r.u)))),
        ("longest input saturation (s)", lambda r: saturation_time(r)["longest_s"]),
        ("theta_p violation (rad)", violation("theta_p")),
        ("v_x violation (m/s)", violation("v_x")),
        ("v_y violation (m/s)", violation("v_y")),
        ("x offset, last 0.5 s (m)", lambda r: steady_state_offset(r, "x")),
        ("y offset, last 0.5 s (m)", lambda r: steady_state_offset(r, "y")),
        ("RMS x error (m)", rms(0)),
        ("RMS y error (m)", rms(1)),
        ("failed QP solves", lambda r: float(np.sum(~r.success))),
    ]
    axes = () if lag_axis is None else (lag_axis,) if isinstance(lag_axis, str) else tuple(lag_axis)
    measures += [(f"{ax} lag behind the reference (s)", functools.partial(tracking_lag, axis=ax)) for ax in axes]
    return [{"quantity": label, "simulation": f(nominal), "experiment-like": f(experiment)} for label, f in measures]


def saturation_time(result, *, tol: float = 1e-9) -> dict:
    """How long the input sits on the torque limit (Fig 14: "saturate the input for a large
    number of timesteps").

    Parameters
    ----------
    result : SimulationResult
    tol : float
        A sample is saturated when some ``|tau_i| >= limit - tol``.

    Returns
    -------
    dict
        ``total_s`` (time with some wheel saturated), ``longest_s`` (longest unbroken stretch),
        ``samples`` (number of saturated instants), ``longest_samples``.
    """
    lim = result.settings.get("torque_limit")
    if lim is None:
        raise ValueError("result.settings has no torque_limit")
    sat = np.max(np.abs(result.u), axis=1) >= float(lim) - tol
    longest = run = 0
    for v in sat:
        run = run + 1 if v else 0
        longest = max(longest, run)
    Ts = float(result.settings["Ts"])
    return {"total_s": float(sat.sum() * Ts), "longest_s": float(longest * Ts), "samples": int(sat.sum()),
            "longest_samples": int(longest)}


def tracking_lag(result, axis: str = "y", *, max_lag: float = 1.5, resolution: float = 1e-3) -> float:
    """Time lag of a coordinate behind its reference (the figure-of-8 lag of Figs 10 and 15).

    The delay ``d`` in ``[0, max_lag]`` that minimises the mean squared difference between
    ``p(t)`` and the (linearly interpolated) reference ``r(t - d)`` over the samples with
    ``t >= max_lag``.

    Parameters
    ----------
    result : SimulationResult
    axis : {"x", "y", "phi"}
    max_lag : float
        Largest delay searched, s.
    resolution : float
        Grid step of the search, s.

    Returns
    -------
    float
        Lag, s.
    """
    i = {"x": 0, "y": 1, "phi": 2}.get(axis)
    if i is None:
        raise ValueError(f"axis must be 'x', 'y' or 'phi', got {axis!r}")
    max_lag = check_pos("max_lag", max_lag)
    t, p, r = result.t, result.x[:, i], result.ref[:, i]
    sel = t >= max_lag
    if sel.sum() < 2:
        raise ValueError(f"the run ({t[-1]:g} s) is too short for max_lag = {max_lag:g} s")
    lags = np.arange(0.0, max_lag + 0.5 * resolution, check_pos("resolution", resolution))
    cost = [np.mean((p[sel] - np.interp(t[sel] - d, t, r)) ** 2) for d in lags]
    return float(lags[int(np.argmin(cost))])


