"""Section IV: the closed loop of the dual-mode MPC on the robot, and the paper's scenarios.

- :mod:`cmdlib.closedloop.references`  sampled references ``r_k`` and the preview window (18):
  steps (Figs 7-8), the lemniscate (Figs 10-11), constants (Fig 9), waypoints (Section VI);
- :mod:`cmdlib.closedloop.loop`        :func:`simulate`, the sample-and-hold loop on the
  nonlinear plant (11) or the linear model (12), and the :class:`Controller` protocol it needs;
- :mod:`cmdlib.closedloop.result`      :class:`SimulationResult` (time series, :class:`RunHealth`,
  summary, the run directory ``timeseries.npz`` / ``summary.json`` / ``timeseries.csv``);
- :mod:`cmdlib.closedloop.metrics`     measurements of a run (torque and output violations,
  stopping distance, MAS entry, cross-coupling, tracking error, overshoot) and summary tables;
- :mod:`cmdlib.closedloop.scenarios`   the paper's named scenarios and :func:`run_scenario`.
"""

from cmdlib.closedloop.loop import FALL_THETA_P, Controller, simulate
from cmdlib.closedloop.metrics import (cross_coupling_peak, final_tracking_error, input_violation, mas_entry_time,
                                       max_abs_input, output_violation, overshoot, stopping_distance_and_time,
                                       summary_rows, tracking_error)
from cmdlib.closedloop.references import (Reference, constant_reference, lemniscate_reference, step_reference,
                                          waypoint_reference)
from cmdlib.closedloop.result import CSV_NAME, FELL_STATUS, NPZ_NAME, SUMMARY_NAME, SimulationResult
from cmdlib.closedloop.scenarios import (SCENARIOS, get_scenario, run_scenario, scenario_names, scenario_rows,
                                         scenario_settings, scenario_summary)

__all__ = [
    # references
    "Reference", "step_reference", "lemniscate_reference", "constant_reference", "waypoint_reference",
    # the loop and its result (the run directory's file names)
    "Controller", "simulate", "FALL_THETA_P", "SimulationResult", "FELL_STATUS", "NPZ_NAME", "CSV_NAME", "SUMMARY_NAME",
    # measurements
    "max_abs_input", "input_violation", "output_violation", "stopping_distance_and_time", "mas_entry_time",
    "cross_coupling_peak", "tracking_error", "final_tracking_error", "overshoot", "summary_rows",
    # scenarios
    "SCENARIOS", "scenario_names", "get_scenario", "scenario_settings", "run_scenario", "scenario_summary",
    "scenario_rows",
]
