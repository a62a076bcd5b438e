"""Closed-loop simulation of the dual-mode MPC (paper Section IV).

Three parts, in the order a reader meets them in Section IV:

1. **References** :class:`Reference` holds sampled references ``r_k = [r_x, r_y, r_phi]_k``
   for ``k = 0, 1, ...`` and serves the controller's preview window; it is held at its last
   value past its end. :func:`step_reference` (Figs 7-8), :func:`lemniscate_reference`
   (Figs 10-11), :func:`constant_reference` (Fig 9) build the paper's references; any
   ``(M, 3)`` array works too.
2. **The loop** :func:`simulate` is sample-and-hold: at every instant ``t_k = k T_s`` the
   controller receives the measured state ``x_k`` and the preview, returns ``u_k``, and ``u_k``
   is held constant while the continuous nonlinear plant of Section II (eq. (11),
   :func:`cmdlib.model.plant`) is integrated over ``[t_k, t_k + T_s]``. The linear
   discrete model ``x_{k+1} = A x_k + B u_k`` (12) of the controller is the alternative
   plant. The result is a :class:`SimulationResult`.
3. **Measurements** plain functions of a result (:func:`max_abs_input`,
   :func:`input_violation`, :func:`output_violation`, :func:`stopping_distance_and_time`,
   :func:`mas_entry_time`, :func:`cross_coupling_peak`, :func:`final_tracking_error`,
   :func:`overshoot`); :meth:`SimulationResult.summary` collects them.

Time convention (the one of ``team/CONTROLLER_SPEC.md``)
---------------------------------------------------------
Row ``k`` of every time series belongs to the instant ``t_k = k T_s``: ``x[k]`` is the state
measured at ``t_k``, ``u[k]`` the input the controller computed from it and applied over
``[t_k, t_{k+1})``, ``ref[k] = r_k`` the reference *at* ``t_k``. The control law (13)+(16)
targets ``r_{k+1}``, so the preview passed at step ``k`` is the ``(n_r + 1, 3)`` array
``[r_{k+1}; r_{k+2}; ...; r_{k+n_r+1}]`` (the held last block of (18)). A run of
``duration`` seconds has ``N = floor(duration / T_s) + 1`` instants ``t_0 .. t_{N-1} <=
duration``; the state after the last input is kept as :attr:`SimulationResult.x_end`.

A loop that runs faster than the reference is sampled (``simulate(..., Ts=0.01,
reference_Ts=0.035)``, Section V's 10 ms updates of the 35 ms controller) holds the
reference between its samples: row ``k`` then carries ``r_{j_k}`` with
``j_k = floor(t_k / reference_Ts)`` and the preview advances in reference samples.

Without preview (``preview=False``) the controller is given the constant window
``[r_{k+1}; ...; r_{k+1}]``: it knows the reference that applies at the next sample but
assumes it stays there (so the feedforward of (30)-(32) is inactive and the reference
change is seen one sample ahead, as by a plain tracking controller).

Integrator
----------
Between samples the plant is integrated with scipy's explicit ``DOP853`` (8th-order
Dormand-Prince) stepped directly, proposing the whole 35 ms hold interval as its first step
(``solve_ivp`` would re-run its initial step-size selection, two extra evaluations and a
conservative first step, on every interval). Measured on 60 random states with clipped-LQR
inputs (Table I model, ``rtol = 1e-8``, ``atol = 1e-10``): DOP853 this way takes 13.4
right-hand-side evaluations per interval (one step, rarely two) with a largest error of
2e-9 against DOP853 at ``rtol = 1e-13``; DOP853 from its own first step 23.4 (4e-9);
RK45 28-31 (7e-9); RK23 ~145; LSODA about twice DOP853's evaluations and far less accurate
at the same tolerances; fixed-step RK4 needs 32 evaluations for 8e-8. On the real closed loop (10 s figure-8,
n_c = 10, 286 intervals) DOP853 this way takes exactly 13 evaluations per interval (3718 in
all) and differs from a run at ``rtol = 1e-12`` by 1.2e-11 at most; through ``solve_ivp``
DOP853 takes 4556 evaluations, RK45 6398 (2e-9) and LSODA 10982 (3e-8). The cost of the
integration is almost entirely the evaluations of :class:`cmdlib.model.Plant` (~60-100 us
each on the 2-core CI machine), about 0.36 s for the 10 s lap against 0.04 s for the
controller. ``method=`` and ``solve_ivp=True`` select the alternatives for comparison.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "STATE_NAMES",
    "INPUT_NAMES",
    "REFERENCE_NAMES",
    "CONSTRAINED_STATES",
    "Reference",
    "step_reference",
    "lemniscate_reference",
    "constant_reference",
    "as_reference",
    "SimulationResult",
    "simulate",
    "max_abs_input",
    "input_violation",
    "output_violation",
    "StoppingMeasure",
    "stopping_distance_and_time",
    "mas_entry_time",
    "cross_coupling_peak",
    "final_tracking_error",
    "tracking_error",
    "overshoot",
]

#: State order of the paper (Section III, after (12)); ``v_x, v_y`` are body-frame velocities.
STATE_NAMES = ("x", "y", "phi", "theta_p", "v_x", "v_y", "phi_dot", "theta_p_dot")
#: Wheel torques tau_1..tau_4, N m.
INPUT_NAMES = ("tau_1", "tau_2", "tau_3", "tau_4")
#: Reference components r = [r_x, r_y, r_phi] (C selects states 0, 1, 2).
REFERENCE_NAMES = ("r_x", "r_y", "r_phi")
#: The softly constrained outputs of (37) and their state indices.
CONSTRAINED_STATES = {"theta_p": 3, "v_x": 4, "v_y": 5, "phi_dot": 6}

_AXES = {"x": 0, "y": 1, "phi": 2}
_VELOCITY_OF_AXIS = {"x": 4, "y": 5, "phi": 6}
_METHODS = ("DOP853", "RK45", "RK23", "Radau", "BDF", "LSODA")


# ---------------------------------------------------------------------------
# References
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Reference:
    """A sampled reference ``r_k``, ``k = 0, 1, ...``, held at its last value past its end.

    Parameters
    ----------
    values : (M, 3) array_like
        ``[r_x, r_y, r_phi]`` at ``k = 0 .. M-1`` (m, m, rad). Stored as a read-only copy.
    Ts : float or None
        Sample time the samples were made for, s. ``None`` means valid at any sample time
        (a constant, or an array the caller sampled at the controller's ``T_s``).
    name : str
        Short label kept in the result's settings.

    Raises
    ------
    ValueError
        For a shape other than ``(M, 3)`` with ``M >= 1``, a non-finite entry or ``Ts <= 0``.
    """

    values: np.ndarray
    Ts: float | None = None
    name: str = "array"

    def __post_init__(self):
        v = np.array(self.values, dtype=float)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 1:
            raise ValueError(f"values must have shape (M, 3) with M >= 1, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("values must be finite, got a non-finite reference sample")
        v.flags.writeable = False
        object.__setattr__(self, "values", v)
        if self.Ts is not None:
            Ts = float(self.Ts)
            if not (math.isfinite(Ts) and Ts > 0):
                raise ValueError(f"Ts must be > 0, got {self.Ts!r}")
            object.__setattr__(self, "Ts", Ts)

    def __len__(self) -> int:
        return self.values.shape[0]

    def at(self, k: int) -> np.ndarray:
        """Reference ``r_k`` (held at the last sample for ``k >= M``).

        Parameters
        ----------
        k : int
            Sample index, ``k >= 0``.

        Returns
        -------
        r : (3,) ndarray
        """
        return self.window(k, 1)[0]

    def window(self, k: int, n: int) -> np.ndarray:
        """``n`` consecutive samples ``[r_k; ...; r_{k+n-1}]`` (held past the end).

        Parameters
        ----------
        k : int
            First sample index, ``k >= 0``.
        n : int
            Number of samples, ``n >= 1``.

        Returns
        -------
        R : (n, 3) ndarray
        """
        if k < 0:
            raise ValueError(f"k must be >= 0, got {k}")
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        idx = np.minimum(np.arange(k, k + n), len(self) - 1)
        return self.values[idx].copy()

    def preview(self, k: int, n_r: int) -> np.ndarray:
        """Preview window at step ``k``: ``[r_{k+1}; ...; r_{k+n_r+1}]`` (eq. (18)).

        Parameters
        ----------
        k : int
            Current sample index.
        n_r : int
            Preview length of the controller; the window has ``n_r + 1`` blocks, the
            last of which the controller holds for ever.

        Returns
        -------
        R : (n_r + 1, 3) ndarray
        """
        return self.window(k + 1, n_r + 1)

    def constant_preview(self, k: int, n_r: int) -> np.ndarray:
        """Window without preview: ``r_{k+1}`` repeated ``n_r + 1`` times.

        Parameters
        ----------
        k : int
            Current sample index.
        n_r : int
            Preview length of the controller.

        Returns
        -------
        R : (n_r + 1, 3) ndarray
        """
        return np.tile(self.at(k + 1), (n_r + 1, 1))

    def sampled(self, N: int) -> np.ndarray:
        """``[r_0; ...; r_{N-1}]``.

        Parameters
        ----------
        N : int
            Number of samples.

        Returns
        -------
        R : (N, 3) ndarray
        """
        return self.window(0, N)


def step_reference(axis: str, t_step: float = 2.0, amplitude: float = 1.0, *, Ts: float = 0.035) -> Reference:
    """Step of one reference component from 0 to ``amplitude`` at ``t_step`` (Figs 7, 8).

    ``r_k = amplitude e_axis`` for ``k T_s >= t_step`` (the first sample at or after the
    step time: ``k_step = ceil(t_step / T_s)``, 58 for 2 s at 35 ms), else 0.

    Parameters
    ----------
    axis : {"x", "y", "phi"}
        Component that steps.
    t_step : float
        Step time, s, ``>= 0``.
    amplitude : float
        Step size, m (x, y) or rad (phi).
    Ts : float
        Sample time, s (REFERENCE_SETTINGS: 0.035).

    Returns
    -------
    Reference
    """
    if axis not in _AXES:
        raise ValueError(f"axis must be one of {sorted(_AXES)}, got {axis!r}")
    if not (math.isfinite(t_step) and t_step >= 0):
        raise ValueError(f"t_step must be >= 0, got {t_step!r}")
    if not (math.isfinite(Ts) and Ts > 0):
        raise ValueError(f"Ts must be > 0, got {Ts!r}")
    k_step = int(math.ceil(t_step / Ts - 1e-9))
    values = np.zeros((k_step + 1, 3))
    values[k_step:, _AXES[axis]] = float(amplitude)
    return Reference(values, Ts=Ts, name=f"step-{axis}({amplitude:g} at {t_step:g} s)")


def lemniscate_reference(a: float = 1.0, lap_time: float = 10.0, Ts: float = 0.035, laps: int = 1) -> Reference:
    """Figure-of-8 (lemniscate of Bernoulli) reference of Figs 10-11, constant phi = 0.

    With ``N = round(lap_time / T_s)`` samples per lap and ``s_k = 2 pi k / N + pi / 2``::

        r_x = a sqrt(2) cos(s) / (sin(s)^2 + 1)
        r_y = a sqrt(2) cos(s) sin(s) / (sin(s)^2 + 1)

    for ``k = 0 .. laps N`` (the closing sample ``k = laps N`` is included, so the held value
    past the end is the origin). It starts at the origin heading down and left, reaches
    ``|r_x| = sqrt(2) a`` and ``|r_y| = a / 2``.

    Parameters
    ----------
    a : float
        Size parameter, m (REFERENCE_SETTINGS: 1).
    lap_time : float
        Duration of one lap, s (paper: 10).
    Ts : float
        Sample time, s.
    laps : int
        Number of laps, ``>= 1``.

    Returns
    -------
    Reference
    """
    if not (math.isfinite(a) and a > 0):
        raise ValueError(f"a must be > 0, got {a!r}")
    if not (math.isfinite(Ts) and Ts > 0):
        raise ValueError(f"Ts must be > 0, got {Ts!r}")
    N = int(round(lap_time / Ts))
    if N < 2:
        raise ValueError(f"lap_time must span at least 2 samples of Ts, got lap_time={lap_time!r}")
    if int(laps) != laps or laps < 1:
        raise ValueError(f"laps must be an integer >= 1, got {laps!r}")
    k = np.arange(int(laps) * N + 1)
    s = 2.0 * np.pi * k / N + np.pi / 2.0
    den = np.sin(s) ** 2 + 1.0
    values = np.zeros((k.size, 3))
    values[:, 0] = a * np.sqrt(2.0) * np.cos(s) / den
    values[:, 1] = a * np.sqrt(2.0) * np.cos(s) * np.sin(s) / den
    return Reference(values, Ts=Ts, name=f"lemniscate(a={a:g}, lap={lap_time:g} s, laps={int(laps)})")


def constant_reference(r=(0.0, 0.0, 0.0)) -> Reference:
    """Constant reference (regulation, Fig 9).

    Parameters
    ----------
    r : (3,) array_like
        ``[r_x, r_y, r_phi]``.

    Returns
    -------
    Reference
    """
    r = np.asarray(r, dtype=float)
    if r.shape != (3,):
        raise ValueError(f"r must have shape (3,), got {r.shape}")
    return Reference(r[None, :], Ts=None, name=f"constant({r[0]:g}, {r[1]:g}, {r[2]:g})")


def as_reference(reference, Ts: float) -> Reference:
    """Coerce a reference argument of :func:`simulate`.

    Parameters
    ----------
    reference : Reference or (3,) or (M, 3) array_like
        A :class:`Reference`, a constant, or samples ``r_0 .. r_{M-1}`` at ``Ts``.
    Ts : float
        The loop's sample time; a :class:`Reference` made for another ``Ts`` is refused.

    Returns
    -------
    Reference
    """
    if isinstance(reference, Reference):
        if reference.Ts is not None and not math.isclose(reference.Ts, Ts, rel_tol=1e-12):
            raise ValueError(f"reference was sampled at Ts={reference.Ts!r} but the loop runs at Ts={Ts!r}")
        return reference
    arr = np.asarray(reference, dtype=float)
    if arr.shape == (3,):
        return constant_reference(arr)
    return Reference(arr, Ts=Ts, name="array")


# ---------------------------------------------------------------------------
# Result
# ---------------------------------------------------------------------------
_SERIES = (
    "t", "x", "u", "ref", "c0", "c_inf", "slack", "J", "solve_time", "step_time",
    "iterations", "status", "success", "in_mas", "safe_action", "clipped",
)


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Time series of one closed-loop run (row ``k`` = instant ``t_k = k T_s``).

    Attributes
    ----------
    t : (N,) ndarray
        Controller instants, s.
    x : (N, 8) ndarray
        Measured state in the paper's order :data:`STATE_NAMES`.
    u : (N, 4) ndarray
        Applied torques, N m (held over ``[t_k, t_{k+1})``).
    ref : (N, 3) ndarray
        Reference ``r_k`` at each instant.
    c0, c_inf : (N, 4) ndarray
        First perturbation block ``c_k`` and the tail perturbation ``c_inf`` (35).
    slack : (N, n_s) ndarray
        Slack values of the QP (36) (``n_s = 0`` without slack).
    J : (N,) ndarray
        Optimal cost of the QP.
    solve_time, step_time : (N,) ndarray
        Wall-clock QP solve time and whole controller step time, s.
    iterations : (N,) ndarray of int
        QP iterations.
    status : (N,) ndarray of str
        Solver status per step.
    success, in_mas, safe_action, clipped : (N,) ndarray of bool
        Solve succeeded; the measured state (with its preview) lies in the MAS, i.e. the
        unconstrained law is optimal; the documented safe action replaced a failed solve;
        the controller had to clip its input to the torque limit.
    x_end : (8,) ndarray
        State at ``t_N = N T_s`` reached with the last input.
    settings : dict
        JSON-able summary of the run: controller settings, plant, backend, reference,
        initial state. Treat as read-only.
    timing : dict
        Wall-clock totals of the run: ``controller_s`` (all controller steps),
        ``integration_s`` (all plant propagation), ``total_s``.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    ref: np.ndarray
    c0: np.ndarray
    c_inf: np.ndarray
    slack: np.ndarray
    J: np.ndarray
    solve_time: np.ndarray
    step_time: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    success: np.ndarray
    in_mas: np.ndarray
    safe_action: np.ndarray
    clipped: np.ndarray
    x_end: np.ndarray
    settings: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)

    def __post_init__(self):
        N = np.asarray(self.t).shape[0]
        shapes = {"x": (N, 8), "u": (N, 4), "ref": (N, 3), "c0": (N, 4), "c_inf": (N, 4)}
        for name in _SERIES + ("x_end",):
            arr = np.asarray(getattr(self, name))
            if name in shapes and arr.shape != shapes[name]:
                raise ValueError(f"{name} must have shape {shapes[name]}, got {arr.shape}")
            if name not in shapes and name not in ("slack", "x_end") and arr.shape != (N,):
                raise ValueError(f"{name} must have shape ({N},), got {arr.shape}")
            arr = arr.copy()
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        if self.slack.ndim != 2 or self.slack.shape[0] != N:
            raise ValueError(f"slack must have shape ({N}, n_s), got {self.slack.shape}")
        if self.x_end.shape != (8,):
            raise ValueError(f"x_end must have shape (8,), got {self.x_end.shape}")

    # -- convenience -------------------------------------------------------
    @property
    def Ts(self) -> float:
        """Sample time of the loop, s."""
        return float(self.settings["Ts"])

    @property
    def n_samples(self) -> int:
        """Number of controller instants ``N``."""
        return int(self.t.shape[0])

    def state(self, name: str) -> np.ndarray:
        """One state trace by its name in :data:`STATE_NAMES`.

        Returns
        -------
        (N,) ndarray
        """
        if name not in STATE_NAMES:
            raise ValueError(f"name must be one of {STATE_NAMES}, got {name!r}")
        return self.x[:, STATE_NAMES.index(name)]

    # -- export ------------------------------------------------------------
    def to_npz(self, path) -> Path:
        """Write every series (same names as the attributes) to a compressed ``.npz``.

        ``settings`` and ``timing`` are stored as JSON strings (``settings_json``,
        ``timing_json``) so the file loads without pickle; :meth:`from_npz` reads it back.

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
        """
        path = Path(path)
        arrays = {name: getattr(self, name) for name in _SERIES + ("x_end",)}
        arrays["status"] = np.asarray(self.status, dtype=str)
        arrays["settings_json"] = np.array(json.dumps(_jsonable(self.settings)))
        arrays["timing_json"] = np.array(json.dumps(_jsonable(self.timing)))
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def from_npz(cls, path) -> "SimulationResult":
        """Read a result written by :meth:`to_npz`.

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        SimulationResult
        """
        with np.load(Path(path), allow_pickle=False) as data:
            kwargs = {name: data[name] for name in _SERIES + ("x_end",) if name in data.files}
            kwargs.setdefault("clipped", np.zeros(data["t"].shape[0], dtype=bool))
            kwargs["settings"] = json.loads(str(data["settings_json"]))
            kwargs["timing"] = json.loads(str(data["timing_json"]))
        return cls(**kwargs)

    def to_csv(self, path) -> Path:
        """Write the time series as one CSV table, a row per instant.

        Columns: ``t``, the states by :data:`STATE_NAMES`, ``tau_1..tau_4``, ``r_x, r_y,
        r_phi``, ``c0_1..4``, ``c_inf_1..4``, ``slack_1..n_s``, ``J``, ``solve_time``,
        ``step_time``, ``iterations``, ``status``, ``success``, ``in_mas``, ``safe_action``.

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
        """
        path = Path(path)
        n_s = self.slack.shape[1]
        header = (
            ["t", *STATE_NAMES, *INPUT_NAMES, *REFERENCE_NAMES]
            + [f"c0_{i + 1}" for i in range(4)]
            + [f"c_inf_{i + 1}" for i in range(4)]
            + [f"slack_{i + 1}" for i in range(n_s)]
            + ["J", "solve_time", "step_time", "iterations", "status", "success", "in_mas", "safe_action", "clipped"]
        )
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for k in range(self.n_samples):
                w.writerow(
                    [repr(float(self.t[k]))]
                    + [repr(float(v)) for v in (*self.x[k], *self.u[k], *self.ref[k], *self.c0[k], *self.c_inf[k], *self.slack[k])]
                    + [repr(float(self.J[k])), repr(float(self.solve_time[k])), repr(float(self.step_time[k]))]
                    + [int(self.iterations[k]), str(self.status[k])]
                    + [int(bool(self.success[k])), int(bool(self.in_mas[k])), int(bool(self.safe_action[k])), int(bool(self.clipped[k]))]
                )
        return path

    # -- measurements ------------------------------------------------------
    def summary(self) -> dict:
        """Measured figures of the run, JSON-able (``None`` where a figure does not apply).

        Keys
        ----
        ``scenario, n_samples, duration, Ts, n_c, backend, plant``;
        ``max_abs_input`` and ``input_violation`` (max |tau| - limit; must stay <= 1e-9);
        ``torque_limit``; ``max_abs_output`` and ``output_violation`` (per constrained state,
        max |x_i| - limit, positive = violated); ``final_tracking_error`` ([x, y, phi] of
        C x - r at the last instant), ``final_position_error`` (m), ``final_heading_error``
        (rad); ``rms_tracking_error`` and ``max_tracking_error`` ([x, y, phi]);
        ``mas_entry_time`` (s, see :func:`mas_entry_time`); ``cross_coupling_peak`` (rad,
        max |phi - r_phi|); ``overshoot`` ({axis: m or rad} for each axis whose reference
        is a single step) and ``overshoot_relative``; ``stopping`` (the fields of
        :class:`StoppingMeasure` when the run starts with a non-zero v_y, else ``None``);
        ``solve_time_median/max``, ``step_time_median/max`` (s), ``step_time_peak_at`` (s),
        ``step_time_max_after_first`` (s, without the first step after ``reset()``, which
        carries the solver's cold start);
        ``iterations_max``, ``n_failed_solves``, ``n_safe_actions``, ``n_clipped``, ``max_slack``,
        ``n_steps_in_mas``; ``timing`` (wall-clock totals).

        Returns
        -------
        dict
        """
        s = self.settings
        e = tracking_error(self)
        fe = final_tracking_error(self)
        overs, overs_rel = {}, {}
        for axis, i in _AXES.items():
            vals = np.unique(self.ref[:, i])
            if vals.size == 2 and self.ref[0, i] != self.ref[-1, i]:
                overs[axis] = overshoot(self, axis)
                overs_rel[axis] = overs[axis] / abs(self.ref[-1, i] - self.ref[0, i])
        stopping = None
        if abs(self.x[0, 5]) > 1e-9:
            stopping = dataclasses.asdict(stopping_distance_and_time(self, axis="y"))
        k_peak = int(np.argmax(self.step_time))
        out = {
            "scenario": s.get("scenario"),
            "n_samples": self.n_samples,
            "duration": float(self.t[-1]),
            "Ts": s.get("Ts"),
            "n_c": s.get("n_c"),
            "n_r": s.get("n_r"),
            "backend": s.get("backend"),
            "plant": s.get("plant"),
            "preview": s.get("preview"),
            "torque_limit": s.get("torque_limit"),
            "max_abs_input": max_abs_input(self),
            "input_violation": input_violation(self),
            "max_abs_output": {n: float(np.max(np.abs(self.x[:, i]))) for n, i in CONSTRAINED_STATES.items()},
            "output_violation": output_violation(self),
            "final_tracking_error": fe.tolist(),
            "final_position_error": float(np.hypot(fe[0], fe[1])),
            "final_heading_error": float(abs(fe[2])),
            "rms_tracking_error": np.sqrt(np.mean(e**2, axis=0)).tolist(),
            "max_tracking_error": np.max(np.abs(e), axis=0).tolist(),
            "mas_entry_time": mas_entry_time(self),
            "cross_coupling_peak": cross_coupling_peak(self),
            "overshoot": overs,
            "overshoot_relative": overs_rel,
            "stopping": stopping,
            "solve_time_median": float(np.median(self.solve_time)),
            "solve_time_max": float(np.max(self.solve_time)),
            "step_time_median": float(np.median(self.step_time)),
            "step_time_max": float(self.step_time[k_peak]),
            "step_time_peak_at": float(self.t[k_peak]),
            "step_time_max_after_first": float(np.max(self.step_time[1:])) if self.n_samples > 1 else None,
            "iterations_max": int(np.max(self.iterations)),
            "n_failed_solves": int(np.sum(~self.success)),
            "n_safe_actions": int(np.sum(self.safe_action)),
            "n_clipped": int(np.sum(self.clipped)),
            "n_steps_in_mas": int(np.sum(self.in_mas)),
            "max_slack": float(np.max(np.abs(self.slack))) if self.slack.size else 0.0,
            "timing": dict(self.timing),
        }
        return _jsonable(out)


def _jsonable(obj):
    """Convert numpy scalars/arrays, tuples and non-finite floats for ``json.dump``."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


# ---------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------
def _settings_dict(settings) -> dict:
    """JSON-able dict of a (nested) settings dataclass."""
    if dataclasses.is_dataclass(settings) and not isinstance(settings, type):
        return {f.name: _settings_dict(getattr(settings, f.name)) for f in dataclasses.fields(settings)}
    return _jsonable(settings)


def _limits(settings) -> tuple[float | None, dict]:
    """Torque limit and output limits ``{theta_p, v_x, v_y, phi_dot}`` of controller settings."""
    lim = getattr(settings, "limits", settings)

    def pick(*names):
        for n in names:
            if hasattr(lim, n):
                return float(getattr(lim, n))
        return None

    torque = pick("torque", "tau", "tau_max", "u_max", "tau_bar", "torque_limit")
    outputs = {
        "theta_p": pick("theta_p", "theta_p_max", "theta_p_limit"),
        "v_x": pick("v_x", "v_x_max", "v_x_limit"),
        "v_y": pick("v_y", "v_y_max", "v_y_limit"),
        "phi_dot": pick("phi_dot", "phi_dot_max", "phi_dot_limit"),
    }
    return torque, outputs


class _DirectStepper:
    """Integrate ``x' = f(x, u)`` over one hold interval by stepping a scipy ``OdeSolver``
    class directly, proposing the whole interval as the first step."""

    def __init__(self, rhs, rtol, atol, method):
        from scipy import integrate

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
                raise RuntimeError(f"plant integration failed on [{t0:g}, {t0 + Ts:g}] s: {msg}")
        self.nfev += solver.nfev
        return np.array(solver.y, dtype=float)


class _SolveIVPStepper:
    """Integrate one hold interval through :func:`scipy.integrate.solve_ivp`."""

    def __init__(self, rhs, rtol, atol, method):
        self._rhs = rhs
        self._rtol, self._atol, self._method = rtol, atol, method
        self.nfev = 0

    def __call__(self, t0, x, u, Ts):
        from scipy.integrate import solve_ivp

        sol = solve_ivp(self._rhs, (t0, t0 + Ts), x, method=self._method, args=(u,), rtol=self._rtol, atol=self._atol)
        if not sol.success:
            raise RuntimeError(f"plant integration failed on [{t0:g}, {t0 + Ts:g}] s: {sol.message}")
        self.nfev += sol.nfev
        return sol.y[:, -1].copy()


def simulate(
    controller,
    x0,
    reference,
    duration: float,
    *,
    plant="nonlinear",
    params=None,
    Ts: float | None = None,
    reference_Ts: float | None = None,
    preview: bool = True,
    progress: bool = False,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    method: str = "DOP853",
    solve_ivp: bool = False,
    name: str | None = None,
) -> SimulationResult:
    """Run the sample-and-hold closed loop of Section IV.

    At ``t_k = k T_s`` the controller gets ``x_k`` and the preview window
    ``[r_{k+1}; ...; r_{k+n_r+1}]`` and returns ``u_k`` (eqs. (32)-(36)); ``u_k`` is held
    while the plant moves to ``x_{k+1}``.

    Parameters
    ----------
    controller : object
        A :class:`cmdlib.controller.DualModeMPC` or any object with ``.design`` (having
        ``.settings`` with ``Ts``, ``n_r`` and ``limits``, and the discrete ``.A (8, 8)``,
        ``.B (8, 4)``), ``.reset()`` and ``.step(x, r_preview)`` returning an object with
        ``u, c0, c_inf, slack, cost`` (or ``J``), ``status, success, iterations,
        solve_time_s, step_time_s, in_mas, used_safe_action`` (and optionally
        ``clipped``). ``reset()`` is called first, so runs do not share warm starts.
    x0 : (8,) array_like
        Initial state, paper order :data:`STATE_NAMES`.
    reference : Reference or (3,) or (M, 3) array_like
        See :func:`as_reference`.
    duration : float
        Run length, s; the instants are ``t_k = k T_s <= duration``.
    plant : {"nonlinear", "linear"} or object
        ``"nonlinear"``: the continuous model (11) of :func:`cmdlib.model.plant` integrated
        between samples; ``"linear"``: ``x_{k+1} = A x_k + B u_k`` (12) with the
        controller's own discrete ``(A, B)`` (re-discretised at ``Ts`` if ``Ts`` differs
        from the design's); an object with ``.rhs(t, x, u)`` is integrated like the
        nonlinear plant.
    params : RobotParams, optional
        Parameters of the plant (default: the design's ``params`` if it has them, else
        Table I). A value different from the design's is a model-mismatch experiment.
    Ts : float, optional
        Loop sample time (default: the controller's ``T_s``).
    reference_Ts : float, optional
        Sample period of the reference and of the preview window (default: the loop's
        ``Ts``, one reference sample per loop instant). Set it to the design's ``T_s`` to
        run a controller more often than it was designed for (Section V: a 35 ms design
        updated every 10 ms): at loop instant ``t_k`` the reference is held at its sample
        ``j_k = floor(t_k / reference_Ts)`` (the one whose interval contains ``t_k``),
        ``ref[k] = r_{j_k}``, and the preview is ``[r_{j_k+1}; ...; r_{j_k+n_r+1}]``, i.e.
        the held reference read at ``t_k + i reference_Ts``, so it still advances in
        ``reference_Ts`` steps. With ``reference_Ts = Ts``, ``j_k = k`` exactly.
    preview : bool
        ``False`` gives the controller the constant window ``r_{k+1}`` (module docstring).
    progress : bool
        Show a tqdm progress bar.
    rtol, atol : float
        Integrator tolerances.
    method : str
        scipy integrator: ``"DOP853"`` (default), ``"RK45"``, ``"RK23"``, ``"Radau"``,
        ``"BDF"``, ``"LSODA"``.
    solve_ivp : bool
        Integrate every interval through ``solve_ivp`` instead of stepping the solver class
        directly (same accuracy; slower because of its per-call start-up).
    name : str, optional
        Scenario name recorded in ``settings["scenario"]``.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError
        Bad shapes, a non-positive duration or an unknown plant/method.
    RuntimeError
        If the integrator fails, the state becomes non-finite, or the controller returns
        a non-finite input (a controller failure must be handled by its safe action).
    """
    design = controller.design
    settings = design.settings
    Ts_design = float(settings.Ts)
    Ts = Ts_design if Ts is None else float(Ts)
    if not (math.isfinite(Ts) and Ts > 0):
        raise ValueError(f"Ts must be > 0, got {Ts!r}")
    if not (math.isfinite(duration) and duration >= 0):
        raise ValueError(f"duration must be >= 0, got {duration!r}")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    x = np.array(x0, dtype=float).reshape(-1)
    if x.shape != (8,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be a finite (8,) vector, got shape {np.shape(x0)}")
    if reference_Ts is None:
        ref = as_reference(reference, Ts)
    else:
        reference_Ts = float(reference_Ts)
        if not (math.isfinite(reference_Ts) and reference_Ts > 0):
            raise ValueError(f"reference_Ts must be > 0, got {reference_Ts!r}")
        ref = as_reference(reference, reference_Ts)
    n_r = getattr(design, "n_r", None)
    n_r = int(settings.n_r if n_r is None else n_r)
    N = int(math.floor(duration / Ts + 1e-9)) + 1
    if params is None:
        params = getattr(design, "params", None)

    if isinstance(plant, str) and plant == "linear":
        if math.isclose(Ts, Ts_design, rel_tol=1e-12):
            A, B = np.asarray(design.A, float), np.asarray(design.B, float)
        else:
            from cmdlib import model

            A, B = model.discretise(*model.linearise(params), Ts)

        def propagate(t0, xk, uk):
            return A @ xk + B @ uk

        plant_name = "linear"
    else:
        if isinstance(plant, str):
            if plant != "nonlinear":
                raise ValueError(f"plant must be 'nonlinear', 'linear' or an object with .rhs, got {plant!r}")
            from cmdlib import model

            rhs = model.plant(params).rhs
            plant_name = "nonlinear"
        elif hasattr(plant, "rhs"):
            rhs = plant.rhs
            plant_name = type(plant).__name__
        else:
            raise ValueError(f"plant must be 'nonlinear', 'linear' or an object with .rhs, got {plant!r}")
        stepper = (_SolveIVPStepper if solve_ivp else _DirectStepper)(rhs, rtol, atol, method)

        def propagate(t0, xk, uk):
            return stepper(t0, xk, uk, Ts)

    t = np.round(np.arange(N) * Ts, 12)
    X = np.zeros((N, 8))
    U = np.zeros((N, 4))
    if reference_Ts is None:
        ref_index = np.arange(N)
        R = ref.sampled(N)
    else:
        ref_index = np.floor(t / reference_Ts + 1e-9).astype(int)
        R = ref.values[np.minimum(ref_index, len(ref) - 1)].copy()
    C0 = np.zeros((N, 4))
    CINF = np.zeros((N, 4))
    J = np.zeros(N)
    solve_time = np.zeros(N)
    step_time = np.zeros(N)
    iterations = np.zeros(N, dtype=int)
    status = np.empty(N, dtype=object)
    success = np.zeros(N, dtype=bool)
    in_mas = np.zeros(N, dtype=bool)
    safe = np.zeros(N, dtype=bool)
    clipped = np.zeros(N, dtype=bool)
    slack_rows = []

    controller.reset()
    t_ctrl = t_int = 0.0
    t_start = time.perf_counter()
    iterator = range(N)
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, desc=name or "simulate", unit="step")
    for k in iterator:
        X[k] = x
        j = int(ref_index[k])
        window = ref.preview(j, n_r) if preview else ref.constant_preview(j, n_r)
        tic = time.perf_counter()
        res = controller.step(x.copy(), window)
        t_ctrl += time.perf_counter() - tic
        u = np.asarray(res.u, dtype=float).reshape(-1)
        if u.shape != (4,) or not np.all(np.isfinite(u)):
            raise RuntimeError(f"controller returned a non-finite or mis-shaped input at t={t[k]:g} s: {res.u!r}")
        U[k] = u
        C0[k] = _vec4(res.c0)
        CINF[k] = _vec4(res.c_inf)
        slack_rows.append(np.zeros(0) if res.slack is None else np.asarray(res.slack, dtype=float).reshape(-1))
        J[k] = float(res.J if hasattr(res, "J") else res.cost)
        solve_time[k] = float(res.solve_time_s)
        step_time[k] = float(res.step_time_s)
        iterations[k] = int(res.iterations)
        status[k] = str(res.status)
        success[k] = bool(res.success)
        in_mas[k] = bool(res.in_mas)
        safe[k] = bool(res.used_safe_action)
        clipped[k] = bool(getattr(res, "clipped", False))
        tic = time.perf_counter()
        x = np.asarray(propagate(t[k], x, u), dtype=float)
        t_int += time.perf_counter() - tic
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"plant state became non-finite after t={t[k]:g} s")
    total = time.perf_counter() - t_start

    n_s = {row.size for row in slack_rows}
    if len(n_s) > 1:
        raise RuntimeError(f"controller returned slack vectors of varying length {sorted(n_s)}")
    slack = np.vstack(slack_rows) if slack_rows and slack_rows[0].size else np.zeros((N, 0))

    torque, outputs = _limits(settings)
    run_settings = {
        "scenario": name,
        "Ts": Ts,
        "Ts_design": Ts_design,
        "reference_Ts": Ts if reference_Ts is None else reference_Ts,
        "n_c": getattr(settings, "n_c", None),
        "n_r": n_r,
        "backend": getattr(controller, "backend", None),
        "plant": plant_name,
        "params": _settings_dict(params) if params is not None else "Table I",
        "preview": bool(preview),
        "reference": ref.name,
        "x0": np.asarray(x0, dtype=float).tolist(),
        "duration": float(duration),
        "integrator": None if plant_name == "linear" else {"method": method, "rtol": rtol, "atol": atol, "solve_ivp": solve_ivp},
        "torque_limit": torque,
        "output_limits": outputs,
        "controller": _settings_dict(settings),
    }
    timing = {"controller_s": t_ctrl, "integration_s": t_int, "total_s": total}
    if plant_name != "linear":
        timing["rhs_evaluations"] = int(stepper.nfev)
    return SimulationResult(
        t=t, x=X, u=U, ref=R, c0=C0, c_inf=CINF, slack=slack, J=J, solve_time=solve_time,
        step_time=step_time, iterations=iterations, status=status.astype(str), success=success,
        in_mas=in_mas, safe_action=safe, clipped=clipped, x_end=x, settings=_jsonable(run_settings), timing=timing,
    )


def _vec4(v) -> np.ndarray:
    """A (4,) float vector from a StepResult field (``None`` means the block is absent: 0)."""
    if v is None:
        return np.zeros(4)
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (4,):
        raise RuntimeError(f"controller returned a perturbation block of shape {v.shape}, expected (4,)")
    return v


# ---------------------------------------------------------------------------
# Measurements
# ---------------------------------------------------------------------------
def max_abs_input(result: SimulationResult) -> float:
    """Largest applied wheel torque ``max_k max_i |tau_i,k|``, N m.

    Returns
    -------
    float
    """
    return float(np.max(np.abs(result.u)))


def input_violation(result: SimulationResult, limit: float | None = None) -> float:
    """``max |tau| - tau_bar`` (N m): <= 0 when the hard input constraint (37) holds.

    Parameters
    ----------
    result : SimulationResult
    limit : float, optional
        Torque limit (default: the controller's, from ``result.settings``).

    Returns
    -------
    float
    """
    if limit is None:
        limit = result.settings.get("torque_limit")
        if limit is None:
            raise ValueError("result.settings has no torque_limit; pass limit=")
    return max_abs_input(result) - float(limit)


def output_violation(result: SimulationResult, limits: dict | None = None) -> dict:
    """``max_k |x_i,k| - limit_i`` per softly constrained state of (37).

    Parameters
    ----------
    result : SimulationResult
    limits : dict, optional
        ``{"theta_p": .., "v_x": .., "v_y": .., "phi_dot": ..}`` (default: the
        controller's). States without a limit are left out.

    Returns
    -------
    dict
        ``{name: violation}``; positive = violated by that much (rad, m/s, rad/s).
    """
    if limits is None:
        limits = result.settings.get("output_limits") or {}
    out = {}
    for name, i in CONSTRAINED_STATES.items():
        lim = limits.get(name)
        if lim is not None:
            out[name] = float(np.max(np.abs(result.x[:, i])) - float(lim))
    return out


@dataclass(frozen=True)
class StoppingMeasure:
    """Stopping figures of a regulation run from an initial velocity (paper Section IV-C).

    Attributes
    ----------
    axis : str
        Axis of motion ("y" for an initial v_y).
    v0 : float
        Initial velocity along it, m/s.
    stopping_distance : float
        Displacement ``(p - p_0) sign(v0)`` at the instant the velocity first falls to zero,
        m (see :func:`stopping_distance_and_time`). ``None`` if the velocity never returns
        to zero.
    stopping_time : float
        That instant, s. ``None`` if it never happens.
    max_excursion : float
        ``max_k |p_k - p_0|`` over the whole run, m.
    return_overshoot : float
        How far the position later crosses the reference on the other side,
        ``max(0, -min_k (p_k - r_k) sign(v0))`` after the stop, m ("no overshoot" in Fig 9).
    mas_entry_time : float
        :func:`mas_entry_time`, s (paper: 0.56 s from v_y = 1 m/s). ``None`` if never.
    """

    axis: str
    v0: float
    stopping_distance: float | None
    stopping_time: float | None
    max_excursion: float
    return_overshoot: float | None
    mas_entry_time: float | None


def stopping_distance_and_time(result: SimulationResult, *, axis: str = "y") -> StoppingMeasure:
    """Stopping distance, stopping time and MAS entry time of a regulation run.

    Definition (used for the paper's "stopping distance of 0.53 m, taking 0.56 s for the
    system to enter S_MAS" from v_y = 1 m/s): the robot starts with velocity ``v0`` along
    ``axis``; the *stopping time* ``t*`` is the first instant at which the velocity
    ``v sign(v0)`` reaches 0 (linearly interpolated between the two samples around the
    sign change); the *stopping distance* is the displacement ``(p(t*) - p_0) sign(v0)``
    with ``p(t*)`` from the sampled position before the crossing plus the trapezoidal
    integral of the interpolated velocity up to ``t*``. The MAS entry time is
    :func:`mas_entry_time`. (The body-frame v_y equals dy/dt while phi = 0, as in this run.)

    Parameters
    ----------
    result : SimulationResult
    axis : {"y", "x"}
        Axis of the initial velocity.

    Returns
    -------
    StoppingMeasure

    Raises
    ------
    ValueError
        If the initial velocity along ``axis`` is zero.
    """
    if axis not in ("x", "y"):
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    ip, iv = _AXES[axis], _VELOCITY_OF_AXIS[axis]
    p = result.x[:, ip] - result.x[0, ip]
    v0 = float(result.x[0, iv])
    if abs(v0) <= 1e-12:
        raise ValueError(f"stopping_distance_and_time needs a non-zero initial v_{axis}, got {v0!r}")
    sgn = math.copysign(1.0, v0)
    v = result.x[:, iv] * sgn
    pp = p * sgn
    t = result.t
    idx = np.flatnonzero(v <= 0.0)
    dist = t_stop = overs = None
    if idx.size:
        k = int(idx[0])
        frac = v[k - 1] / (v[k - 1] - v[k])  # in (0, 1]
        dt = frac * (t[k] - t[k - 1])
        t_stop = float(t[k - 1] + dt)
        dist = float(pp[k - 1] + 0.5 * v[k - 1] * dt)
        r = (result.ref[:, ip] - result.x[0, ip]) * sgn
        overs = float(max(0.0, -np.min(pp[k:] - r[k:])))
    return StoppingMeasure(
        axis=axis,
        v0=v0,
        stopping_distance=dist,
        stopping_time=t_stop,
        max_excursion=float(np.max(np.abs(p))),
        return_overshoot=overs,
        mas_entry_time=mas_entry_time(result),
    )


def mas_entry_time(result: SimulationResult) -> float | None:
    """Time the state enters the MAS for good: ``t_k`` of the first ``k`` with ``in_mas``
    true at ``k`` and every later instant.

    Returns
    -------
    float or None
        ``None`` if the run ends outside the MAS.
    """
    m = np.asarray(result.in_mas, dtype=bool)
    if m.size == 0 or not m[-1]:
        return None
    out = np.flatnonzero(~m)
    k = 0 if out.size == 0 else int(out[-1]) + 1
    return float(result.t[k])


def cross_coupling_peak(result: SimulationResult) -> float:
    """``max_k |phi_k - r_phi,k|``, rad: the v_x-phi cross-coupling of Fig 11 (paper 2e-2).

    Returns
    -------
    float
    """
    return float(np.max(np.abs(result.x[:, 2] - result.ref[:, 2])))


def tracking_error(result: SimulationResult) -> np.ndarray:
    """Tracking error ``C x_k - r_k`` at every instant.

    Returns
    -------
    (N, 3) ndarray
        Columns x (m), y (m), phi (rad).
    """
    return result.x[:, :3] - result.ref


def final_tracking_error(result: SimulationResult) -> np.ndarray:
    """Tracking error ``C x - r`` at the last instant.

    Returns
    -------
    (3,) ndarray
        x (m), y (m), phi (rad).
    """
    return tracking_error(result)[-1].copy()


def overshoot(result: SimulationResult, axis: str) -> float:
    """Overshoot of a step response along ``axis``.

    With ``r_0`` and ``r_end`` the first and last reference values, the overshoot is
    ``max(0, max_k (p_k - r_end) sign(r_end - r_0))`` (m or rad), taken over the samples at
    and after the step.

    Parameters
    ----------
    result : SimulationResult
    axis : {"x", "y", "phi"}

    Returns
    -------
    float

    Raises
    ------
    ValueError
        If the reference does not change along ``axis``.
    """
    if axis not in _AXES:
        raise ValueError(f"axis must be one of {sorted(_AXES)}, got {axis!r}")
    i = _AXES[axis]
    r0, r1 = result.ref[0, i], result.ref[-1, i]
    if r1 == r0:
        raise ValueError(f"the reference does not step along {axis!r}")
    k_step = int(np.flatnonzero(result.ref[:, i] != r0)[0])
    sgn = math.copysign(1.0, r1 - r0)
    return float(max(0.0, np.max((result.x[k_step:, i] - r1) * sgn)))
