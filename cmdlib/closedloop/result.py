"""The record of one closed-loop run: :class:`SimulationResult`, its health, summary and files.

Row ``k`` belongs to ``t_k = k T_s`` (:mod:`cmdlib.closedloop.loop`); :attr:`SimulationResult.health`
says whether the run can be trusted, :meth:`~SimulationResult.summary` collects the measurements
of :mod:`cmdlib.closedloop.metrics`, :meth:`~SimulationResult.save` writes a run directory.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cmdlib.closedloop.metrics import (cross_coupling_peak, final_tracking_error, input_violation, longest_run,
                                       mas_entry_time, max_abs_input, overshoot, stopping_distance_and_time,
                                       tracking_error)
from cmdlib.closedloop.references import AXES
from cmdlib.model import INPUT_NAMES, N_Y, OUTPUT_NAMES, OUTPUT_STATE_INDICES, REFERENCE_NAMES, STATE_NAMES
from cmdlib.report import atomic_write, to_jsonable, write_json, write_text

__all__ = ["RunHealth", "SimulationResult", "FELL_STATUS", "NPZ_NAME", "CSV_NAME", "SUMMARY_NAME"]

#: Status of the last row of a run that stopped because the robot fell (no input computed).
FELL_STATUS = "fell"
#: File names of a run directory written by :meth:`SimulationResult.save`.
NPZ_NAME, CSV_NAME, SUMMARY_NAME = "timeseries.npz", "timeseries.csv", "summary.json"

_SERIES = ("t", "x", "u", "ref", "c0", "c_inf", "slack", "J", "solve_time", "step_time",
           "iterations", "status", "success", "in_mas", "safe_action", "clipped", "excess")
#: Which model's names size the state and input series: ``"x"`` (and ``x_end``) the state, the others the inputs.
_WIDTH_OF = {"x": "state_names", "u": "input_names", "c0": "input_names", "c_inf": "input_names"}


def _model_names(settings: Mapping[str, Any]) -> dict:
    """The names of the run's model (``settings["model"]`` of :func:`cmdlib.closedloop.simulate`; else the CMD's)."""
    names = dict(settings.get("model") or {})
    cmd = {"state_names": STATE_NAMES, "input_names": INPUT_NAMES, "output_names": OUTPUT_NAMES,
           "output_state_indices": OUTPUT_STATE_INDICES}
    return {key: tuple(names.get(key, value)) for key, value in cmd.items()}


@dataclass(frozen=True)
class RunHealth:
    """Whether a closed-loop run can be trusted, in one value.

    A run that fell (``|theta_p|`` reached the fall angle :data:`cmdlib.closedloop.FALL_THETA_P`,
    or the state became non-finite) stopped there: its series end at the fall (``truncated``).
    The fallen instant has no control step.
    """

    fell: bool
    fall_time: float | None          # s
    fall_reason: str | None          # what was seen (the angle, or the non-finite state)
    truncated: bool                  # the series end before the requested duration (only after a fall)
    n_control_steps: int             # instants at which the controller computed an input
    n_qp_failures: int               # control steps whose QP failed (the safe action was applied)
    longest_safe_action_run: int     # consecutive safe actions, steps
    ended_in_safe_action: bool       # the QP never recovered
    ended_in_mas: bool               # the last instant lies in the MAS (false for a run that fell)
    n_clipped: int            # control steps whose input needed the safety clip
    input_violation: float    # largest excess max |u| - tau_max of the controller's input before the clip, N m

    @property
    def ok(self) -> bool:
        """The robot did not fall and the QP recovered from every failure."""
        return not (self.fell or self.ended_in_safe_action)


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Time series of one closed-loop run (row ``k`` = instant ``t_k = k T_s``).

    The state columns follow the run model's ``state_names`` (``settings["model"]``: the paper's
    :data:`cmdlib.model.STATE_NAMES`, or the TWIP's seven), the input columns its
    ``input_names``.  ``x_end`` is the state at ``t_N`` reached with the last input (for a run
    that fell: the fallen state, maybe non-finite).  ``settings`` is the JSON-able record of the
    run (controller settings, plant, backend, reference, initial state; read-only); ``timing``
    the wall-clock totals (``controller_s``, ``integration_s``, ``total_s``).
    """

    t: np.ndarray              # (N,) instants, s
    x: np.ndarray              # (N, 8) measured states
    u: np.ndarray              # (N, 4) applied torques, N m, held over [t_k, t_k+1)
    ref: np.ndarray            # (N, 3) reference r_k
    c0: np.ndarray             # (N, 4) first perturbation block c_k
    c_inf: np.ndarray          # (N, 4) tail perturbation (35)
    slack: np.ndarray          # (N, n_s) slacks of the QP (36)
    J: np.ndarray              # (N,) optimal cost
    solve_time: np.ndarray     # (N,) QP solve, s
    step_time: np.ndarray      # (N,) whole controller step, s
    iterations: np.ndarray     # (N,) int
    status: np.ndarray         # (N,) str (FELL_STATUS on the fallen instant)
    success: np.ndarray        # (N,) bool: the QP solve succeeded
    in_mas: np.ndarray         # (N,) bool: the state (with its preview) lies in the MAS
    safe_action: np.ndarray    # (N,) bool: the safe action replaced a failed solve
    clipped: np.ndarray        # (N,) bool: the input needed the safety clip
    excess: np.ndarray         # (N,) max_i |u_i| - tau_max before the clip, N m
    x_end: np.ndarray          # (8,)
    settings: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)
    fall_time: float | None = None
    fall_reason: str | None = None

    def __post_init__(self):
        N = np.asarray(self.t).shape[0]
        if N < 1:
            raise ValueError("a result needs at least one instant, got t of length 0")
        names = _model_names(self.settings)
        widths = {key: len(names[of]) for key, of in _WIDTH_OF.items()} | {"ref": N_Y}
        for name in _SERIES + ("x_end",):
            arr = np.asarray(getattr(self, name))
            if name in widths and arr.shape != (N, widths[name]):
                raise ValueError(f"{name} must have shape {(N, widths[name])}, got {arr.shape}")
            if name not in widths and name not in ("slack", "x_end") and arr.shape != (N,):
                raise ValueError(f"{name} must have shape ({N},), got {arr.shape}")
            arr = arr.copy()
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        if self.slack.ndim != 2 or self.slack.shape[0] != N:
            raise ValueError(f"slack must have shape ({N}, n_s), got {self.slack.shape}")
        if self.x_end.shape != (widths["x"],):
            raise ValueError(f"x_end must have shape ({widths['x']},), got {self.x_end.shape}")
        if self.fall_time is not None:
            object.__setattr__(self, "fall_time", float(self.fall_time))

    # -- convenience -------------------------------------------------------
    @property
    def Ts(self) -> float:
        """Sample time of the loop, s."""
        return float(self.settings["Ts"])

    @property
    def n_samples(self) -> int:
        """Number of controller instants ``N``."""
        return int(self.t.shape[0])

    @property
    def fell(self) -> bool:
        """The robot fell and the run stopped there (see :class:`RunHealth`)."""
        return self.fall_time is not None

    @property
    def health(self) -> RunHealth:
        """Whether the run can be trusted (:class:`RunHealth`)."""
        controlled = self.status != FELL_STATUS
        n_steps = int(np.sum(controlled))
        safe = self.safe_action[controlled]
        last = int(np.flatnonzero(controlled)[-1]) if n_steps else None
        requested = self.settings.get("duration")
        return RunHealth(
            fell=self.fell, fall_time=self.fall_time, fall_reason=self.fall_reason,
            truncated=self.fell and requested is not None and float(self.t[-1]) < float(requested) - 1e-9,
            n_control_steps=n_steps, n_qp_failures=int(np.sum(~self.success[controlled])),
            longest_safe_action_run=longest_run(safe),
            ended_in_safe_action=bool(last is not None and self.safe_action[last]),
            ended_in_mas=bool(not self.fell and self.in_mas[-1]), n_clipped=int(np.sum(self.clipped)),
            input_violation=input_violation(self),
        )

    @property
    def state_names(self) -> tuple:
        """Names of the columns of :attr:`x` (the run's model; :data:`cmdlib.model.STATE_NAMES` for the CMD)."""
        return _model_names(self.settings)["state_names"]

    @property
    def input_names(self) -> tuple:
        """Names of the columns of :attr:`u` (:data:`cmdlib.model.INPUT_NAMES` for the CMD)."""
        return _model_names(self.settings)["input_names"]

    @property
    def constrained_states(self) -> dict:
        """The softly constrained outputs of (37) of the run's model: ``{name: column of x}``."""
        names = _model_names(self.settings)
        return dict(zip(names["output_names"], names["output_state_indices"]))

    def state(self, name: str) -> np.ndarray:
        """One state trace (N,) by its name in :attr:`state_names`."""
        names = self.state_names
        if name not in names:
            raise ValueError(f"name must be one of {names}, got {name!r}")
        return self.x[:, names.index(name)]

    def with_timings(self, step_time: Any, solve_time: Any) -> SimulationResult:
        """The same run with other per-step times (e.g. the minimum over replays of its steps,
        :mod:`cmdlib.analysis.timing`), so trajectories and times belong together.

        ``step_time`` and ``solve_time`` are (N,) whole-step and QP times, s, finite and >= 0
        (else a ValueError naming the argument); every other field is unchanged.
        """
        times = {}
        for name, value in (("step_time", step_time), ("solve_time", solve_time)):
            arr = np.asarray(value, dtype=float)
            if arr.shape != (self.n_samples,):
                raise ValueError(f"{name} must have shape ({self.n_samples},), got {arr.shape}")
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(f"{name} must be finite and >= 0")
            times[name] = arr
        return dataclasses.replace(self, **times)

    # -- export ------------------------------------------------------------
    def to_npz(self, path) -> Path:
        """Write every series (named as the fields) to a compressed ``.npz``, atomically; returns the path.

        ``settings``, ``timing`` and :attr:`health` go in as JSON strings (``settings_json``,
        ``timing_json``, ``health_json``), so the file loads without pickle (:meth:`from_npz`).
        """
        arrays = {name: getattr(self, name) for name in _SERIES + ("x_end",)}
        arrays["status"] = np.asarray(self.status, dtype=str)
        arrays["settings_json"] = np.array(json.dumps(to_jsonable(self.settings)))
        arrays["timing_json"] = np.array(json.dumps(to_jsonable(self.timing)))
        arrays["health_json"] = np.array(json.dumps(to_jsonable(self.health)))
        return atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))

    @classmethod
    def from_npz(cls, path) -> SimulationResult:
        """Read a result written by :meth:`to_npz` (ValueError for a file without ``clipped`` and
        ``excess``, written before the input was measured before the clip)."""
        with np.load(Path(path), allow_pickle=False) as data:
            missing = [name for name in ("clipped", "excess") if name not in data.files]
            if missing:
                raise ValueError(f"{path}: no {' or '.join(missing)} series (written before the input was measured "
                                 "before the clip); run the simulation again")
            kwargs = {name: data[name] for name in _SERIES + ("x_end",) if name in data.files}
            kwargs["settings"] = json.loads(str(data["settings_json"]))
            kwargs["timing"] = json.loads(str(data["timing_json"]))
            if "health_json" in data.files:
                health = json.loads(str(data["health_json"]))
                kwargs["fall_time"], kwargs["fall_reason"] = health["fall_time"], health["fall_reason"]
        return cls(**kwargs)

    def csv_text(self) -> str:
        """The time series as one CSV table, a row per instant (the columns: ``header`` below)."""
        n_s, n_u = self.slack.shape[1], self.u.shape[1]
        header = (
            ["t", *self.state_names, *self.input_names, *REFERENCE_NAMES] + [f"c0_{i + 1}" for i in range(n_u)]
            + [f"c_inf_{i + 1}" for i in range(n_u)] + [f"slack_{i + 1}" for i in range(n_s)]
            + ["J", "solve_time", "step_time", "iterations", "status", "success", "in_mas", "safe_action", "clipped",
               "excess"]
        )
        buf = io.StringIO(newline="")
        w = csv.writer(buf)
        w.writerow(header)
        for k in range(self.n_samples):
            floats = (self.t[k], *self.x[k], *self.u[k], *self.ref[k], *self.c0[k], *self.c_inf[k], *self.slack[k],
                      self.J[k], self.solve_time[k], self.step_time[k])
            flags = (self.success[k], self.in_mas[k], self.safe_action[k], self.clipped[k])
            w.writerow([repr(float(v)) for v in floats] + [int(self.iterations[k]), str(self.status[k])]
                       + [int(bool(f)) for f in flags] + [repr(float(self.excess[k]))])
        return buf.getvalue()

    def to_csv(self, path) -> Path:
        """Write :meth:`csv_text` to ``path``, atomically; returns the path."""
        return write_text(path, self.csv_text())

    def save(self, directory, *, csv: bool = False, summary: Mapping[str, Any] | None = None) -> dict:
        """Write the run directory: ``timeseries.npz``, optionally ``timeseries.csv``, ``summary.json``.

        The directory never mixes two runs: an earlier ``summary.json`` is removed first and
        written last (without it the directory holds an interrupted write), an earlier
        ``timeseries.csv`` is removed when this run writes none; ``summary.json`` lists the
        files under ``"files"``.  ``summary`` (default :meth:`summary`) may add, e.g., a
        scenario's figure and paper values.  Returns file name -> path of every file written.
        """
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        (out / SUMMARY_NAME).unlink(missing_ok=True)
        if not csv:
            (out / CSV_NAME).unlink(missing_ok=True)
        written = {NPZ_NAME: self.to_npz(out / NPZ_NAME)}
        if csv:
            written[CSV_NAME] = self.to_csv(out / CSV_NAME)
        data = dict(self.summary() if summary is None else summary)
        data["files"] = sorted([*written, SUMMARY_NAME])
        written[SUMMARY_NAME] = write_json(out / SUMMARY_NAME, data)
        return written

    # -- measurements ------------------------------------------------------
    def summary(self) -> dict:
        """Measured figures of the run, JSON-able (``None`` where a figure does not apply).

        The run's settings, ``health`` (:class:`RunHealth`), ``max_abs_input`` (applied),
        ``input_violation`` (largest excess before the safety clip); per constrained state
        ``max_abs_output`` and ``output_violation`` (positive = violated); the tracking figures of
        :mod:`cmdlib.closedloop.metrics` (``overshoot`` of single steps, ``stopping`` for a start
        with v_y != 0); the solver's (``step_time_max_after_first`` leaves out the cold first
        step); ``timing``.
        """
        s = self.settings
        health = self.health
        out = {"scenario": s.get("scenario"), "n_samples": self.n_samples, "duration": float(self.t[-1]),
               **{k: s.get(k) for k in ("Ts", "n_c", "n_r", "backend", "plant", "preview")},
               "health": health, "torque_limit": s.get("torque_limit"), "max_abs_input": max_abs_input(self),
               "input_violation": input_violation(self),
               "max_abs_output": {n: float(np.max(np.abs(self.x[:, i]))) for n, i in self.constrained_states.items()},
               "output_violation": self._output_violation(), **self._tracking_summary(),
               **self._solver_summary(health.n_qp_failures), "timing": dict(self.timing)}
        return to_jsonable(out)

    def _output_violation(self) -> dict:
        """:func:`cmdlib.closedloop.output_violation` on the run model's constrained outputs."""
        limits = self.settings.get("output_limits") or {}
        return {name: float(np.max(np.abs(self.x[:, i])) - float(limits[name]))
                for name, i in self.constrained_states.items() if limits.get(name) is not None}

    def _tracking_summary(self) -> dict:
        """The tracking part of :meth:`summary`."""
        e = tracking_error(self)
        fe = final_tracking_error(self)
        overs, overs_rel = {}, {}
        for axis, i in AXES.items():
            vals = np.unique(self.ref[:, i])
            if vals.size == 2 and self.ref[0, i] != self.ref[-1, i]:
                overs[axis] = overshoot(self, axis)
                overs_rel[axis] = overs[axis] / abs(self.ref[-1, i] - self.ref[0, i])
        stopping = None
        if "v_y" in self.state_names and abs(self.x[0, self.state_names.index("v_y")]) > 1e-9:
            stopping = dataclasses.asdict(stopping_distance_and_time(self, axis="y"))
        return {"final_tracking_error": fe.tolist(), "final_position_error": float(np.hypot(fe[0], fe[1])),
                "final_heading_error": float(abs(fe[2])), "rms_tracking_error": np.sqrt(np.mean(e**2, axis=0)).tolist(),
                "max_tracking_error": np.max(np.abs(e), axis=0).tolist(), "mas_entry_time": mas_entry_time(self),
                "cross_coupling_peak": cross_coupling_peak(self), "overshoot": overs, "overshoot_relative": overs_rel,
                "stopping": stopping}

    def _solver_summary(self, n_failed_solves: int) -> dict:
        """The controller part of :meth:`summary` (times, iterations, failures)."""
        k_peak = int(np.argmax(self.step_time))
        return {"solve_time_median": float(np.median(self.solve_time)),
                "solve_time_max": float(np.max(self.solve_time)), "step_time_median": float(np.median(self.step_time)),
                "step_time_max": float(self.step_time[k_peak]), "step_time_peak_at": float(self.t[k_peak]),
                "step_time_max_after_first": float(np.max(self.step_time[1:])) if self.n_samples > 1 else None,
                "iterations_max": int(np.max(self.iterations)), "n_failed_solves": n_failed_solves,
                "n_safe_actions": int(np.sum(self.safe_action)), "n_clipped": int(np.sum(self.clipped)),
                "n_steps_in_mas": int(np.sum(self.in_mas)),
                "max_slack": float(np.max(np.abs(self.slack))) if self.slack.size else 0.0}
