"""``simulate SCENARIO --out DIR``: run a named closed-loop scenario of Section IV and write its run directory.

Writes ``DIR/timeseries.npz`` (every series of :class:`cmdlib.closedloop.SimulationResult` under
its field name, e.g. ``t`` (N,), ``x`` (N, 8) in the paper's state order, ``u`` (N, 4), ``ref``
(N, 3), ``excess`` (max |u| - limit before the safety clip), and ``settings_json``,
``timing_json`` and ``health_json``), ``DIR/summary.json`` (:func:`cmdlib.closedloop.scenario_summary`: the
measured figures, ``health``, ``figure``, ``description``, ``paper`` and ``files``) and, with
``--csv``, ``DIR/timeseries.csv``.  Outside checks read these names: keep them.

The TWIP scenarios (``twip-step-forward``, ``twip-step-heading``) write the same files for the
two-wheeled pendulum: ``x`` is (N, 7) in the order of :data:`cmdlib.model.twip.TWIP_STATE_NAMES`
(``x, y, phi, theta_p, v, phi_dot, theta_p_dot``), ``u``, ``c0`` and ``c_inf`` are (N, 2)
(``tau_1, tau_2``), ``ref`` stays (N, 3) (``r_x = 0``); ``settings_json`` names the model and
its states under ``"model"`` and the CSV header carries the TWIP's names.  See
:meth:`cmdlib.closedloop.SimulationResult.save` for how a directory never mixes two runs.
"""

from __future__ import annotations

import argparse
import sys

from cmdlib import lazy
from cmdlib.cli.common import (BACKENDS, EXIT_FAILED_CHECK, EXIT_FELL, EXIT_OK, HEADING_SCENARIOS, INPUT_LIMIT_TOL,
                               MAX_N_C, SCENARIO_NAMES, CLIError, bounded_int, check_output_dir, finite_float,
                               output_path, parse_assignments, scenario_states)

__all__ = ["add_parser", "run"]

closedloop = lazy.module("cmdlib.closedloop")
export = lazy.module("cmdlib.export")

_EPILOG = f"""exit status:
  {EXIT_OK}  the run finished, the robot stayed up and the torque limit held
  {EXIT_FAILED_CHECK}  the controller's input exceeded the hard torque limit by more than {INPUT_LIMIT_TOL:g} N m
     before its safety clip (summary.json "input_violation"; files written)
  2  bad arguments (one line on stderr, nothing computed)
  {EXIT_FELL}  the robot fell (|theta_p| reached the fall angle, or a non-finite state; the run stops
     there) or the QP never recovered (the last step still applied the safe action); files written,
     summary.json "health" says which
"""


class _HelpWithScenarios(argparse.Action):
    """``-h/--help`` that lists the scenarios with their descriptions (read from the library: help
    is the one answer of ``simulate`` that imports it without running)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        listing = "\n".join(f"  {name:<16s} {sc.describe()}" for name, sc in closedloop.SCENARIOS.items())
        parser.epilog = f"scenarios:\n{listing}\n\n{_EPILOG}"
        parser.print_help()
        parser.exit()


def compiled_controller(design):
    """The design's exported C step (``--controller c``): :func:`cmdlib.export.compiled_controller`."""
    return export.compiled_controller(design)


def add_parser(subparsers) -> None:
    """Register ``simulate`` and its options."""
    p = subparsers.add_parser("simulate", add_help=False, epilog=_EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter,
                              description="Run a Section IV scenario on the nonlinear (or linear) plant.")
    p.add_argument("-h", "--help", action=_HelpWithScenarios, help="show this help message and exit")
    p.add_argument("scenario", metavar="SCENARIO", choices=SCENARIO_NAMES, help="scenario name (listed below)")
    p.add_argument("--nc", type=bounded_int(1, MAX_N_C), default=None, metavar="N",
                   help="control horizon n_c = n_r (default: the scenario's)")
    p.add_argument("--backend", default="daqp", choices=BACKENDS, help="QP backend (default: daqp)")
    p.add_argument("--controller", default="python", choices=("python", "c"),
                   help="python: DualModeMPC with --backend (default); c: the design exported as C and compiled "
                        "once (cmdlib.export.compiled_controller; needs cc)")
    p.add_argument("--plant", default="nonlinear", choices=("nonlinear", "linear"),
                   help="plant model (default: nonlinear)")
    p.add_argument("--no-preview", action="store_true", help="give the controller a constant preview r_{k+1}")
    p.add_argument("--phi", type=finite_float, default=None, metavar="PHI",
                   help="heading of the heading-step scenario, rad (default 1.5; other scenarios have no heading "
                        "option)")
    p.add_argument("--x0", action="append", default=[], metavar="STATE=VALUE",
                   help="start from the scenario's initial state with this state replaced (repeatable), "
                        "e.g. --x0 v_y=-1.93 --x0 phi_dot=2.9")
    p.add_argument("--csv", action="store_true", help="also write DIR/timeseries.csv")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.add_argument("--out", required=True, type=output_path, metavar="DIR", help="output directory (created)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the scenario, write the run directory, print one line; the exit status of the epilog."""
    out = args.out
    options = {} if args.phi is None else {"phi": args.phi}
    if options and args.scenario not in HEADING_SCENARIOS:
        raise CLIError(f"--phi applies only to a scenario with a heading option "
                       f"({', '.join(HEADING_SCENARIOS)}), not to {args.scenario}")
    if args.scenario in HEADING_SCENARIOS and args.plant == "linear":
        raise CLIError(f"{args.scenario} needs the nonlinear plant (the heading-aware controller leaves phi = 0, "
                       "where the linear model (12) holds), not --plant linear")
    x0 = parse_assignments(args.x0, "--x0", scenario_states(args.scenario))
    check_output_dir(out, "--out")
    make = compiled_controller if args.controller == "c" else None
    result = closedloop.run_scenario(args.scenario, n_c=args.nc, backend=args.backend, plant=args.plant,
                                     make_controller=make, preview=not args.no_preview, progress=args.progress,
                                     options=options, x0=x0)
    summary = closedloop.scenario_summary(result)
    written = result.save(out, csv=args.csv, summary=summary)
    health = result.health
    print(f"{args.scenario}: {summary['n_samples']} steps, max |tau| = {summary['max_abs_input']:.6g} N m, "
          f"final error = {summary['final_tracking_error']}, MAS entry = {summary['mas_entry_time']} s, "
          f"step time median/max = {1e3 * summary['step_time_median']:.3f}/{1e3 * summary['step_time_max']:.3f} ms; "
          f"wrote {' and '.join(str(p) for p in written.values())}")
    status = EXIT_OK
    viol = summary["input_violation"]
    if viol > INPUT_LIMIT_TOL:
        print(f"cmdlib simulate: error: torque limit exceeded by {viol:.3g} N m before the safety clip "
              f"({health.n_clipped} steps clipped)", file=sys.stderr)
        status = EXIT_FAILED_CHECK
    if health.fell:
        print(f"cmdlib simulate: error: the robot fell at t = {health.fall_time:g} s ({health.fall_reason})",
              file=sys.stderr)
        status = EXIT_FELL
    elif health.ended_in_safe_action:
        print(f"cmdlib simulate: error: the QP never recovered: the run ended in the safe action "
              f"({health.n_qp_failures} failed solves)", file=sys.stderr)
        status = EXIT_FELL
    return status
