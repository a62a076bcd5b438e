"""The controller exported as self-contained C, in the closed loop and timed without Python (layer 5).

* :mod:`~cmdlib.export.writer`: :func:`export_controller` writes one design as a C99 directory
  (its data as exact hexadecimal floats, the allocation-free step ``cmd_mpc.c`` that does what
  :meth:`cmdlib.controller.DualModeMPC.step` does, DAQP's C sources, a Makefile, a replay driver).
* :mod:`~cmdlib.export.compiled`: :class:`CompiledMPC`, the compiled step behind the closed loop's
  controller protocol (ctypes); :func:`replay_trace` (the C step timed by its driver),
  :func:`footprint` (section sizes of the build), :func:`compiled_controller` (a cached build).
* :mod:`~cmdlib.export.equality`: closed loops with the Python and the C step compared step by
  step (:func:`compare_scenarios`, :func:`compare_campaign`), :func:`deployment_report` and the
  chapter's tables.
"""

from cmdlib.export.compiled import (PARAMS, SETTINGS_NAMES, CompiledMPC, compiled_controller, footprint,
                                    named_design, replay_trace)
from cmdlib.export.equality import (EMBEDDED_TARGET, TORQUE_TOL, compare_campaign, compare_scenarios,
                                    comparison_rows, deployment_report, equality_rows, footprint_rows, load_report,
                                    timing_rows)
from cmdlib.export.writer import PRECISIONS, daqp_sources, export_controller

__all__ = ["PRECISIONS", "SETTINGS_NAMES", "PARAMS", "TORQUE_TOL", "EMBEDDED_TARGET", "export_controller",
           "daqp_sources", "named_design", "CompiledMPC", "compiled_controller", "replay_trace", "footprint",
           "compare_scenarios", "compare_campaign", "deployment_report", "load_report", "comparison_rows",
           "equality_rows", "footprint_rows", "timing_rows"]
