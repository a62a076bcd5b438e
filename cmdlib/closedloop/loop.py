"""The sample-and-hold closed loop of Section IV: :func:`simulate`.

At ``t_k = k T_s`` the controller gets the measured ``x_k`` and the preview, returns ``u_k``, and
``u_k`` is held while the continuous nonlinear plant (11) (:func:`cmdlib.model.plant`) or the
linear model (12) moves to ``x_{k+1}``; the result is a :class:`cmdlib.closedloop.SimulationResult`.

Time convention: row ``k`` of every series belongs to ``t_k``: ``x[k]`` measured there,
``u[k]`` applied over ``[t_k, t_{k+1})``, ``ref[k] = r_k``.  The law (13)+(16) targets
``r_{k+1}``, so the preview at step ``k`` is ``[r_{k+1}; ...; r_{k+n_r+1}]`` (18); without
preview it is ``r_{k+1}`` repeated (the feedforward of (30)-(32) inactive).  ``duration`` gives
``N = floor(duration / T_s) + 1`` instants; the state after the last input is ``x_end``.  A loop
faster than its reference (``reference_Ts``, Section V's 10 ms updates of the 35 ms design)
holds the reference: row ``k`` carries ``r_{j_k}``, ``j_k = floor(t_k / reference_Ts)``.

Falls: the model has no floor, so the loop stops when ``|theta_p|`` reaches ``fall_angle``
(:data:`FALL_THETA_P`, the body on the ground: a body as deep as the wheels touches at pi/2, a
deeper one earlier) and says so in ``SimulationResult.health``; the fallen instant is the last
row (``u = 0``, status ``"fell"``).  A non-finite state or an interval the integrator cannot
cross ends the run the same way.  The controller's per-step log messages are held back and one
warning with the counts is logged at the end of a failing run.

Integrator: scipy's ``DOP853`` stepped directly with the whole hold interval as its first step
(``solve_ivp`` would re-run its step-size selection on every interval); ``method=`` and
``solve_ivp=True`` select the alternatives (``tests/test_simulate.py`` checks the default
against a tight ``solve_ivp`` run).
"""

from __future__ import annotations

import logging
import math
import sys
import time
from contextlib import contextmanager
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy import integrate

from cmdlib import model
from cmdlib.closedloop.references import Reference, as_reference
from cmdlib.closedloop.result import FELL_STATUS, SimulationResult
from cmdlib.report import to_jsonable
from cmdlib.validate import check_pos

__all__ = ["Controller", "ControllerStep", "simulate", "FALL_THETA_P", "MAX_STEPS", "METHODS"]

logger = logging.getLogger(__name__)

#: |theta_p| at which the robot counts as fallen (the body on the ground, see the module docstring), rad.
FALL_THETA_P = math.pi / 2 - 0.1
#: Largest number of loop instants of one run (about 9.7 h of simulated time at T_s = 35 ms,
#: ~0.3 GB of series); a longer run is refused before any memory is allocated.
MAX_STEPS = 1_000_000
#: scipy integrators accepted by ``simulate(method=...)``.
METHODS = ("DOP853", "RK45", "RK23", "Radau", "BDF", "LSODA")


@runtime_checkable
class ControllerStep(Protocol):
    """What a controller step returns (the fields of :class:`cmdlib.controller.StepResult`)."""

    u: Any
    c0: Any
    c_inf: Any
    slack: Any
    cost: float
    status: str
    success: bool
    iterations: int
    solve_time_s: float
    step_time_s: float
    in_mas: bool
    used_safe_action: bool
    excess: float       # max_i |u_i| - tau_max of the controller's input before its safety clip, N m
    clipped: bool


@runtime_checkable
class Controller(Protocol):
    """What :func:`simulate` needs of a controller (:class:`cmdlib.controller.DualModeMPC` offers it).

    ``design`` has ``settings`` (with ``Ts``, ``n_c`` and ``limits``: ``torque`` and one limit
    per constrained output of the model, ``theta_p``, ``v_x``, ``v_y``, ``phi_dot`` for the CMD),
    the preview length ``n_r``, the discrete model ``A (8, 8)``, ``B (8, 4)`` and the robot
    ``params`` it was made for (``None`` for Table I; a model value such as
    :data:`cmdlib.model.TWIP_MODEL`, whose controller may predict only a subsystem).
    """

    @property
    def design(self) -> Any:
        """The controller's design (settings, limits, model)."""

    @property
    def backend(self) -> str | None:
        """Name of the QP backend, or None."""

    def reset(self) -> None:
        """Forget everything of a previous run (warm starts, observers)."""

    def step(self, x: np.ndarray, r_preview: np.ndarray) -> ControllerStep:
        """The input for the measured state ``x`` and the preview ``(n_r + 1, 3)``."""


# --------------------------------------------------------------------------- Plant propagation
class _DirectStepper:
    """Integrate ``x' = f(x, u)`` over one hold interval by stepping a scipy ``OdeSolver``
    class directly, proposing the whole interval as the first step."""

    def __init__(self, rhs, rtol, atol, method):
        self._rhs = rhs
        self._rtol, self._atol = rtol, atol
        self._cls = getattr(integrate, method)
        self.nfev = 0

    def __call__(self, t0, x, u, Ts):
        rhs = self._rhs
        t1 = t0 + Ts
        solver = self._cls(lambda t, y: rhs(t, y, u), t0, x, t1, rtol=self._rtol, atol=self._atol, first_step=t1 - t0)
        while solver.status == "running":
            msg = solver.step()
            if solver.status == "failed":
                self.nfev += solver.nfev
                raise _IntegrationFailed(f"integration failed on [{t0:g}, {t1:g}] s: {msg}")
        self.nfev += solver.nfev
        return np.array(solver.y, dtype=float)


class _IntegrationFailed(RuntimeError):
    """The integrator could not cross a hold interval (on this smooth model: the state diverged)."""


class _SolveIVPStepper:
    """Integrate one hold interval through :func:`scipy.integrate.solve_ivp`."""

    def __init__(self, rhs, rtol, atol, method):
        self._rhs = rhs
        self._rtol, self._atol, self._method = rtol, atol, method
        self.nfev = 0

    def __call__(self, t0, x, u, Ts):
        sol = integrate.solve_ivp(self._rhs, (t0, t0 + Ts), x, method=self._method, args=(u,), rtol=self._rtol,
                                  atol=self._atol)
        self.nfev += sol.nfev
        if not sol.success:
            raise _IntegrationFailed(f"integration failed on [{t0:g}, {t0 + Ts:g}] s: {sol.message}")
        return sol.y[:, -1].copy()


class _LinearPlant:
    """The discrete prediction model as the plant: ``x_{k+1} = A x_k + B u_k``, equation (12) of the paper."""

    nfev = None

    def __init__(self, A, B):
        self.A, self.B = A, B

    def __call__(self, t0, x, u, Ts):
        return self.A @ x + self.B @ u


def _propagator(plant, design, robot, Ts, Ts_design, integrator: dict):
    """``(propagate(t0, x, u, Ts) -> x_next, plant name)`` for the ``plant`` argument of :func:`simulate`.

    ``robot`` is the model value of the plant; the linear plant is the controller's own
    ``(A, B)`` when it predicts the model's whole state at the loop's ``Ts``, else ``robot``'s
    zero-order hold (the TWIP's full seven states, its controller predicting six).
    """
    if isinstance(plant, str) and plant == "linear":
        n_x = len(robot.state_names)
        if math.isclose(Ts, Ts_design, rel_tol=1e-12) and np.shape(design.A) == (n_x, n_x):
            A, B = np.asarray(design.A, float), np.asarray(design.B, float)
        else:
            A, B = robot.discretise(Ts)
        return _LinearPlant(A, B), "linear"
    if isinstance(plant, str) and plant == "nonlinear":
        rhs, name = robot.plant().rhs, "nonlinear"
    elif not isinstance(plant, str) and callable(getattr(plant, "rhs", None)):
        rhs, name = plant.rhs, type(plant).__name__
    else:
        raise ValueError(f"plant must be 'nonlinear', 'linear' or an object with .rhs, got {plant!r}")
    stepper = _SolveIVPStepper if integrator["solve_ivp"] else _DirectStepper
    return stepper(rhs, integrator["rtol"], integrator["atol"], integrator["method"]), name


# --------------------------------------------------------------------------- Arguments
def _initial_state(x0, state_names: tuple) -> np.ndarray:
    """``x0`` as a finite real vector of the model's state (``state_names``), else one ValueError naming ``x0``."""
    arr = np.asarray(x0)
    if np.iscomplexobj(arr):
        raise ValueError("x0 must be real, got complex values")
    n_x = len(state_names)
    if arr.shape != (n_x,):
        raise ValueError(f"x0 must have shape ({n_x},) (the state {', '.join(state_names)}), got shape {arr.shape}")
    try:
        arr = np.array(arr, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"x0 must hold numbers, got {x0!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"x0 must be finite, got {arr.tolist()}")
    return arr


def _instants(duration, Ts: float) -> int:
    """Number of loop instants ``N = floor(duration / Ts) + 1``, bounded by :data:`MAX_STEPS`."""
    try:
        d = float(duration)
    except (TypeError, ValueError):
        raise ValueError(f"duration must be a number >= 0, got {duration!r}") from None
    if not (math.isfinite(d) and d >= 0):
        raise ValueError(f"duration must be >= 0, got {duration!r}")
    N = int(math.floor(d / Ts + 1e-9)) + 1
    if N > MAX_STEPS:
        raise ValueError(f"duration={duration!r} s is {N} instants of Ts = {Ts:g} s, more than MAX_STEPS = "
                         f"{MAX_STEPS}; split the run")
    return N


def _integrator(method, rtol, atol, solve_ivp) -> dict:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    return {"method": method, "rtol": check_pos("rtol", rtol), "atol": check_pos("atol", atol),
            "solve_ivp": bool(solve_ivp)}


def _fall_angle(fall_angle) -> float:
    try:
        v = float(fall_angle)
    except (TypeError, ValueError):
        raise ValueError(f"fall_angle must be a number > 0, got {fall_angle!r}") from None
    if not v > 0:  # math.inf: never by angle (a non-finite state still ends the run)
        raise ValueError(f"fall_angle must be > 0, got {fall_angle!r}")
    return v


# --------------------------------------------------------------------------- The series of one run
class _Series:
    """Preallocated time series of a run, filled one instant at a time."""

    def __init__(self, N: int, n_x: int, n_u: int, torque_limit: float):
        self.n_u = n_u
        self.torque_limit = torque_limit
        self.X = np.zeros((N, n_x))
        self.U = np.zeros((N, n_u))
        self.C0 = np.zeros((N, n_u))
        self.CINF = np.zeros((N, n_u))
        self.J = np.zeros(N)
        self.solve_time = np.zeros(N)
        self.step_time = np.zeros(N)
        self.iterations = np.zeros(N, dtype=int)
        self.status = np.empty(N, dtype=object)
        self.success = np.zeros(N, dtype=bool)
        self.in_mas = np.zeros(N, dtype=bool)
        self.safe = np.zeros(N, dtype=bool)
        self.clipped = np.zeros(N, dtype=bool)
        self.excess = np.zeros(N)
        self.slack_rows: list[np.ndarray] = []

    def record(self, k: int, x: np.ndarray, res: ControllerStep, t_k: float) -> np.ndarray:
        """Store instant ``k``; returns the checked input ``u_k``."""
        self.X[k] = x
        u = np.asarray(res.u, dtype=float).reshape(-1)
        if u.shape != (self.n_u,) or not np.all(np.isfinite(u)):
            raise RuntimeError(f"controller returned a non-finite or mis-shaped input at t={t_k:g} s: {res.u!r}")
        self.U[k] = u
        self.C0[k] = _vector("c0", res.c0, self.n_u)
        self.CINF[k] = _vector("c_inf", res.c_inf, self.n_u)
        self.slack_rows.append(np.asarray(res.slack, dtype=float).reshape(-1))
        self.J[k] = float(res.cost)
        self.solve_time[k] = float(res.solve_time_s)
        self.step_time[k] = float(res.step_time_s)
        self.iterations[k] = int(res.iterations)
        self.status[k] = str(res.status)
        self.success[k] = bool(res.success)
        self.in_mas[k] = bool(res.in_mas)
        self.safe[k] = bool(res.used_safe_action)
        self.clipped[k] = bool(res.clipped)
        self.excess[k] = float(res.excess)
        return u

    def record_fall(self, k: int, x: np.ndarray) -> None:
        """Store the fallen instant ``k``: no input (u = 0, so excess = -tau_max), status :data:`FELL_STATUS`."""
        self.X[k] = x
        self.excess[k] = -self.torque_limit
        self.status[k] = FELL_STATUS
        self.slack_rows.append(np.zeros_like(self.slack_rows[-1]) if self.slack_rows else np.zeros(0))

    def arrays(self, n: int) -> dict:
        """The first ``n`` instants as the series of :class:`SimulationResult`."""
        n_s = {row.size for row in self.slack_rows[:n]}
        if len(n_s) > 1:
            raise RuntimeError(f"controller returned slack vectors of varying length {sorted(n_s)}")
        slack = np.vstack(self.slack_rows[:n]) if self.slack_rows[0].size else np.zeros((n, 0))
        return dict(x=self.X[:n], u=self.U[:n], c0=self.C0[:n], c_inf=self.CINF[:n], slack=slack, J=self.J[:n],
                    solve_time=self.solve_time[:n], step_time=self.step_time[:n], iterations=self.iterations[:n],
                    status=self.status[:n].astype(str), success=self.success[:n], in_mas=self.in_mas[:n],
                    safe_action=self.safe[:n], clipped=self.clipped[:n], excess=self.excess[:n])


def _vector(name: str, v, n_u: int) -> np.ndarray:
    """A (n_u,) float vector from a controller-step field."""
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (n_u,):
        raise RuntimeError(f"controller returned {name} of shape {v.shape}, expected ({n_u},)")
    return v


class _HeldBack(logging.Filter):
    """Holds back the per-step messages of the controller's loggers during a run, counting them."""

    def __init__(self):
        super().__init__()
        self.count = 0
        self.first: str | None = None

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.CRITICAL:
            return True
        self.count += 1
        if self.first is None:
            self.first = record.getMessage()
        return False


@contextmanager
def _one_report_per_run():
    """Hold back the messages of every ``cmdlib`` logger but this module's while the loop runs.

    The loggers are module-level (``logging.getLogger(__name__)``), so those of the controller
    exist once its module is imported; a filter on a logger applies to the records it creates.
    """
    held = _HeldBack()
    loggers = [lg for name, lg in list(logging.Logger.manager.loggerDict.items())
               if isinstance(lg, logging.Logger) and name.split(".")[0] == "cmdlib" and name != __name__]
    for lg in loggers:
        lg.addFilter(held)
    try:
        yield held
    finally:
        for lg in loggers:
            lg.removeFilter(held)


def _report(result: SimulationResult, held: _HeldBack) -> None:
    """The one warning of a run that fell, failed solves, clipped inputs or logged messages."""
    h = result.health
    parts = []
    if h.fell:
        parts.append(f"the robot fell at t = {h.fall_time:g} s ({h.fall_reason}); the run stops there")
    if h.n_qp_failures:
        end = ", not recovered at the end" if h.ended_in_safe_action else ""
        parts.append(f"{h.n_qp_failures} of {h.n_control_steps} QP solves failed (safe action applied; longest run "
                     f"{h.longest_safe_action_run} steps{end})")
    if h.n_clipped:
        parts.append(f"{h.n_clipped} inputs clipped to the torque limit (largest excess before the clip "
                     f"{h.input_violation:.3g} N m)")
    if held.count:
        parts.append(f"{held.count} controller messages held back (first: {held.first})")
    if parts:
        logger.warning("%s: %s; per-step details in the result (status, success, safe_action, clipped)",
                       result.settings.get("scenario") or "simulate", "; ".join(parts))


# --------------------------------------------------------------------------- The loop
def _run(controller, x, ref: Reference, t, ref_index, n_r, preview, propagate, Ts, fall_angle, progress, name, robot):
    """Run the loop; ``(series, n rows, x_end, fall (time, reason) or None, timing)``."""
    N = t.shape[0]
    series = _Series(N, x.shape[0], len(robot.input_names), float(controller.design.settings.limits.torque))
    i_theta = robot.state_names.index("theta_p")
    controller.reset()
    t_ctrl = t_int = 0.0
    t_start = time.perf_counter()
    iterator = range(N)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=name or "simulate", unit="step", file=sys.stderr)
    n, fall = N, None
    for k in iterator:
        if abs(x[i_theta]) >= fall_angle:
            series.record_fall(k, x)
            n, fall = k + 1, (float(t[k]), f"|theta_p| = {abs(x[i_theta]):.3g} rad >= {fall_angle:.3g} rad")
            break
        j = int(ref_index[k])
        window = ref.preview(j, n_r) if preview else ref.constant_preview(j, n_r)
        tic = time.perf_counter()
        res = controller.step(x.copy(), window)
        t_ctrl += time.perf_counter() - tic
        u = series.record(k, x, res, t[k])
        tic = time.perf_counter()
        try:
            x = np.asarray(propagate(t[k], x, u, Ts), dtype=float)
            reason = "the state became non-finite"
        except _IntegrationFailed as exc:
            x, reason = np.full(series.X.shape[1], np.nan), f"the state diverged: {exc}"
        t_int += time.perf_counter() - tic
        if not np.all(np.isfinite(x)):
            n, fall = k + 1, (float(t[k] + Ts), reason)
            break
    timing = {"controller_s": t_ctrl, "integration_s": t_int, "total_s": time.perf_counter() - t_start}
    if propagate.nfev is not None:
        timing["rhs_evaluations"] = int(propagate.nfev)
    return series, n, x, fall, timing


def simulate(controller: Controller, x0, reference, duration: float, *, plant="nonlinear", params=None,
             Ts: float | None = None, reference_Ts: float | None = None, preview: bool = True, progress: bool = False,
             rtol: float = 1e-8, atol: float = 1e-10, method: str = "DOP853", solve_ivp: bool = False,
             name: str | None = None, fall_angle: float = FALL_THETA_P) -> SimulationResult:
    """Run the sample-and-hold closed loop of Section IV (module docstring).

    The result is truncated at a fall, which ``result.health`` reports (no exception).

    Parameters
    ----------
    controller : Controller
        A :class:`cmdlib.controller.DualModeMPC` or any object with ``.design``, ``.backend``,
        ``.reset()`` (called first) and ``.step(x, r_preview)`` returning a :class:`ControllerStep`.
    x0 : (8,) array_like
        Initial state, real and finite, in the plant model's ``state_names`` order ((7,) for
        the TWIP).
    reference : Reference or (3,) or (M, 3) array_like
        See :func:`cmdlib.closedloop.references.as_reference`.
    duration : float
        Run length, s (at most :data:`MAX_STEPS` instants).
    plant : {"nonlinear", "linear"} or object
        The continuous model (11) integrated between samples; or ``x_{k+1} = A x_k + B u_k``
        (12) with the controller's ``(A, B)`` (re-discretised at another ``Ts``); or an object
        with ``.rhs(t, x, u)``, integrated like (11).
    params : RobotParams or model value, optional
        The plant's parameters or model (default the design's): another value is a
        model-mismatch experiment.
    Ts : float, optional
        Loop sample time (default the design's ``T_s``).
    reference_Ts : float, optional
        Sample period of the reference and the preview (default ``Ts``); the design's ``T_s``
        runs a controller faster than it was designed for (module docstring).
    preview : bool
        ``False`` gives the controller the constant window ``r_{k+1}``.
    progress : bool
        Show a tqdm progress bar.
    rtol, atol : float
        Integrator tolerances, > 0.
    method : str
        scipy integrator, one of :data:`METHODS`.
    solve_ivp : bool
        Integrate each interval through ``solve_ivp`` (same accuracy, slower).
    name : str, optional
        Scenario name recorded in ``settings["scenario"]``.
    fall_angle : float
        ``|theta_p|`` at which the run stops as a fall, rad (``math.inf``: never by angle).

    Raises
    ------
    ValueError
        Naming the argument: a bad, complex or non-finite ``x0``, a negative or too long
        duration, a non-positive ``Ts``, ``reference_Ts``, ``rtol``, ``atol`` or
        ``fall_angle``, an unknown plant or method.
    TypeError
        If ``controller`` does not offer :class:`Controller`.
    RuntimeError
        If the controller returns a non-finite input.

    Examples
    --------
    >>> from cmdlib.closedloop import simulate, step_reference
    >>> from cmdlib.controller import DualModeMPC, design_controller, paper_settings
    >>> mpc = DualModeMPC(design_controller(paper_settings()))
    >>> result = simulate(mpc, [0] * 8, step_reference("y", 0.5, 0.5), 3.0)
    >>> result.n_samples, result.health.ok, result.health.n_clipped
    (86, True, 0)
    >>> round(float(result.x[-1, 1]), 2)                      # y reached the 0.5 m step
    0.5
    """
    if not isinstance(controller, Controller):
        raise TypeError(f"controller must offer design, backend, reset() and step(x, r_preview), "
                        f"got {type(controller).__name__}")
    design = controller.design
    settings = design.settings
    Ts_design = float(settings.Ts)
    Ts = Ts_design if Ts is None else check_pos("Ts", Ts)
    N = _instants(duration, Ts)
    params = design.params if params is None else params
    robot = model.as_model(params)
    x = _initial_state(x0, robot.state_names)
    integrator = _integrator(method, rtol, atol, solve_ivp)
    fall_angle = _fall_angle(fall_angle)
    t = np.round(np.arange(N) * Ts, 12)
    if reference_Ts is None:
        ref = as_reference(reference, Ts)
        ref_index = np.arange(N)
    else:
        reference_Ts = check_pos("reference_Ts", reference_Ts)
        ref = as_reference(reference, reference_Ts)
        ref_index = np.floor(t / reference_Ts + 1e-9).astype(int)
    propagate, plant_name = _propagator(plant, design, robot, Ts, Ts_design, integrator)
    with _one_report_per_run() as held:
        series, n, x_end, fall, timing = _run(controller, x, ref, t, ref_index, int(design.n_r), preview,
                                              propagate, Ts, fall_angle, progress, name, robot)
    R = ref.values[np.minimum(ref_index[:n], len(ref) - 1)].copy()
    limits = settings.limits
    run_settings = {
        "scenario": name, "Ts": Ts, "Ts_design": Ts_design,
        "reference_Ts": Ts if reference_Ts is None else reference_Ts,
        "n_c": settings.n_c, "n_r": int(design.n_r), "backend": controller.backend, "plant": plant_name,
        "params": to_jsonable(params) if params is not None else "Table I",
        "preview": bool(preview), "reference": ref.name, "x0": x.tolist(), "duration": float(duration),
        "integrator": None if plant_name == "linear" else dict(integrator), "torque_limit": float(limits.torque),
        "output_limits": {o: float(getattr(limits, o)) for o in robot.output_names},
        "model": {"name": robot.name, "state_names": robot.state_names, "input_names": robot.input_names,
                  "output_names": robot.output_names, "output_state_indices": robot.output_state_indices},
        "fall_angle": fall_angle, "controller": to_jsonable(settings),
    }
    fall_time, fall_reason = (None, None) if fall is None else fall
    result = SimulationResult(t=t[:n], ref=R, x_end=x_end, settings=to_jsonable(run_settings), timing=timing,
                              fall_time=fall_time, fall_reason=fall_reason, **series.arrays(n))
    _report(result, held)
    return result
