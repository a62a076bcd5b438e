"""The controller exported as self-contained C, in the closed loop and timed without Python (layer 5).

* :mod:`~cmdlib.export.writer`: :func:`export_controller` writes one design as a C99 directory
  (its data as exact hexadecimal floats, the allocation-free step ``cmd_mpc.c`` that does what
  :meth:`cmdlib.controller.DualModeMPC.step` does, DAQP's C sources, a Makefile, a replay driver).
* :mod:`~cmdlib.export.compiled`: :class:`CompiledMPC`, the compiled step behind the closed loop's
  controller protocol (ctypes); :func:`replay_trace` (the C step timed by its driver),
  :func:`footprint` (section sizes of the build), :func:`compiled_controller` (a cached build).
* :mod:`~cmdlib.export.equality`: closed loops with the Python and the C step compared step by
  step (:func:`compare_scenarios`, :func:`compare_campaign`) and :func:`deployment_report`.
"""

from cmdlib.export.compiled import (PARAMS, SETTINGS_NAMES, CompiledMPC, ReplayResult, compiled_controller,
                                    footprint, named_design, replay_trace)
from cmdlib.export.equality import (C_TARGETS, EMBEDDED_TARGET, EQUALITY_SCENARIOS, TORQUE_TOL, RunComparison, compare_campaign,
                                    compare_closed_loops, compare_scenarios, comparison_rows, deployment_report,
                                    equality_rows, equality_summary, footprint_rows, load_report, timing_rows)
from cmdlib.export.writer import PRECISIONS, daqp_sources, export_controller

__all__ = ["PRECISIONS", "SETTINGS_NAMES", "PARAMS", "export_controller", "daqp_sources", "named_design",
           "CompiledMPC", "compiled_controller", "replay_trace", "ReplayResult", "footprint", "EQUALITY_SCENARIOS",
           "TORQUE_TOL", "RunComparison", "compare_closed_loops", "compare_scenarios", "compare_campaign",
           "equality_summary", "deployment_report", "EMBEDDED_TARGET", "load_report", "comparison_rows",
           "equality_rows", "footprint_rows", "C_TARGETS", "timing_rows"]
