"""``bench``: time the whole control step per QP backend on the paper's scenarios.

``python -m cmdlib bench [--quick] [--nc N ...] [--backends B ...] [--scenarios S ...]
[--json FILE] [--report FILE]`` runs :func:`cmdlib.analysis.benchmark.run_benchmark` and
prints the table of records (with the ratios to ``cvxpy-clarabel``), the pooled table, the
targets and the one-off costs.  Files are written only when asked for: ``--report FILE`` the
full report (``machine``, ``config``, ``method``, ``records``, ``pooled``, ``one_off``,
``targets``, ``errors``; the committed ones are ``data/benchmarks/bench-<quick|full>.json``),
``--json FILE`` the list of records ``{"scenario", "nc", "backend", "median_ms", "p99_ms",
"max_ms", ...}`` (keep these names); ``--c`` adds the rows of the exported C step (``backend``
``"c"`` and ``"c-single"``, the same fields).  Both paths are checked before anything is timed.

Unless ``--no-pin`` is given or the BLAS variables are already 1, the command re-executes
itself with :data:`cmdlib.analysis.machine.BLAS_THREAD_VARS` set to 1 (before numpy is
imported) and returns the child's exit status (:func:`run`).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
from typing import Any

from cmdlib import lazy
from cmdlib.cli.common import (BACKENDS, EXIT_FAILED_CHECK, EXIT_INTERRUPTED, EXIT_OK, MAX_N_C, SCENARIO_NAMES,
                               CLIError, bounded_int, check_output_file, output_path, positive_int)

__all__ = ["add_parser", "add_arguments", "config_from_args", "argv", "run"]

benchmark = lazy.module("cmdlib.analysis.benchmark")
machine = lazy.module("cmdlib.analysis.machine")
timing = lazy.module("cmdlib.analysis.timing")
report_module = lazy.module("cmdlib.report")

#: ``cmdlib.analysis.timing.FULL_N_C`` and ``PAPER_SCENARIOS``: the full benchmark's horizons and
#: scenarios (shown in the help; see :mod:`cmdlib.cli.common`).
FULL_N_C = (5, 10, 15, 20, 28, 40)
PAPER_SCENARIOS = ("step-y", "step-x", "disturbance-vy", "figure8")

#: Options of ``bench`` as ``(dest, flag, kind)``; kind ``"flag"`` (store_true), ``"list"`` or
#: ``"value"``.  :func:`argv` rebuilds the command line from them for the pinned child process.
OPTIONS = (
    ("quick", "--quick", "flag"), ("json", "--json", "value"), ("report", "--report", "value"),
    ("no_report", "--no-report", "flag"), ("nc", "--nc", "list"), ("backends", "--backends", "list"),
    ("scenarios", "--scenarios", "list"), ("repeats", "--repeats", "value"), ("stride", "--stride", "value"),
    ("max_steps", "--max-steps", "value"), ("plant", "--plant", "value"), ("no_one_off", "--no-one-off", "flag"),
    ("no_pin", "--no-pin", "flag"), ("no_skip_in_mas", "--no-skip-in-mas", "flag"),
    ("start_table", "--start-table", "flag"), ("c", "--c", "flag"),
)
#: Backends ``--c`` adds (timed at every step): the exported C step in double and single precision.
C_BACKENDS = ("c", "c-single")
#: ``bench`` option -> :class:`~cmdlib.analysis.timing.BenchConfig` field it overrides.
_CONFIG_FIELDS = (("nc", "n_c"), ("backends", "backends"), ("scenarios", "scenarios"), ("repeats", "repeats"),
                  ("stride", "stride"), ("max_steps", "max_steps"), ("plant", "plant"))


def add_parser(subparsers) -> None:
    """Register ``bench`` on the subcommand parsers of :func:`cmdlib.cli.build_parser`."""
    p = subparsers.add_parser("bench", description="Real-time benchmark of the controller (Section IV timing); "
                                                   "see cmdlib.analysis.timing.")
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(parser) -> None:
    """Declare the options of ``python -m cmdlib bench`` on an :class:`argparse.ArgumentParser`."""
    parser.add_argument("--quick", action="store_true",
                        help="y step and figure-of-8 at n_c = 10, 28, all backends (< 2 min)")
    parser.add_argument("--json", type=output_path, default=None, metavar="FILE",
                        help="write the records as a JSON list to FILE")
    parser.add_argument("--report", type=output_path, default=None, metavar="FILE",
                        help="write the full report to FILE (the committed ones: "
                             "data/benchmarks/bench-<quick|full>.json); default: no report")
    parser.add_argument("--no-report", action="store_true",
                        help="do not write the full report (the default; excludes --report)")
    parser.add_argument("--nc", type=bounded_int(1, MAX_N_C), nargs="+", default=None, metavar="N",
                        help=f"horizons n_c = n_r (default {' '.join(map(str, FULL_N_C))}; quick 10 28)")
    parser.add_argument("--backends", nargs="+", choices=BACKENDS, default=None, metavar="B",
                        help=f"backends (default all: {' '.join(BACKENDS)})")
    parser.add_argument("--scenarios", nargs="+", choices=SCENARIO_NAMES, default=None, metavar="S",
                        help=f"scenarios (default {' '.join(PAPER_SCENARIOS)}; quick step-y figure8)")
    parser.add_argument("--repeats", type=positive_int, default=None, metavar="R",
                        help="replays of every-step backends (default 5; quick 3)")
    parser.add_argument("--stride", type=positive_int, default=None, metavar="K",
                        help="subset backends: every K-th QP step plus peaks and reference events "
                             "(default 5; quick 10)")
    parser.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                        help="time only the first N steps of each closed loop")
    parser.add_argument("--plant", choices=("nonlinear", "linear"), default=None,
                        help="plant of the replayed closed loop (default nonlinear)")
    parser.add_argument("--no-one-off", action="store_true",
                        help="skip the one-off costs (model derivation, design/MAS, feasibility)")
    parser.add_argument("--no-skip-in-mas", action="store_true",
                        help="solve the QP at every step, also where the state is in the MAS")
    parser.add_argument("--start-table", action="store_true",
                        help="DAQP starts the first step of each run from the stored working sets of the "
                             "campaign's first steps (cmdlib.analysis.start_tables)")
    parser.add_argument("--c", action="store_true",
                        help="also time the exported C step, double and single precision (backends c and c-single, "
                             "built with cc once, timed at every step by its replay driver)")
    parser.add_argument("--no-pin", action="store_true",
                        help="run in this process without re-executing with BLAS pinned to one thread")


def config_from_args(args):
    """The :class:`~cmdlib.analysis.timing.BenchConfig` of parsed ``bench`` options (its ``ValueError`` if invalid)."""
    base = timing.quick_config() if args.quick else timing.full_config()
    over: dict[str, Any] = {}
    for dest, key in _CONFIG_FIELDS:
        value = getattr(args, dest, None)
        if value is not None:
            over[key] = tuple(value) if isinstance(value, list) else value
    if "n_c" in over and base.design_n_c is not None:
        over["design_n_c"] = tuple(n for n in base.design_n_c if n in over["n_c"]) or None
    for dest, key, value in (("no_one_off", "one_off", False), ("no_skip_in_mas", "skip_qp_in_mas", False),
                             ("start_table", "start_table", True)):
        if getattr(args, dest, False):
            over[key] = value
    if getattr(args, "c", False):
        extra = tuple(b for b in C_BACKENDS if b not in over.get("backends", base.backends))
        over["backends"] = tuple(over.get("backends", base.backends)) + extra
        over["every_step_backends"] = tuple(base.every_step_backends) + extra
    return dataclasses.replace(base, **over) if over else base


def argv(args) -> list[str]:
    """The ``bench`` command line (list of str) that reproduces parsed options, for the pinned child process."""
    out = []
    for dest, flag, kind in OPTIONS:
        value = getattr(args, dest, None)
        if kind == "flag":
            if value:
                out.append(flag)
        elif value is not None:
            out.append(flag)
            out.extend(str(v) for v in value) if kind == "list" else out.append(str(value))
    return out


def _print_report(report) -> None:
    markdown_table, formats = report_module.markdown_table, timing.FORMATS
    print(markdown_table(timing.record_rows(report.records), formats=formats))
    if report.pooled:
        print("\nPooled over scenarios (per n_c and backend):")
        print(markdown_table(timing.record_rows(report.pooled), formats=formats))
    if report.targets:
        print("\nTargets:")
        for t in benchmark.target_rows(report.targets):
            measured = "-" if t["measured"] is None else format(t["measured"], ".3g")
            print(f"  [{t['status']}] {t['target']}: {measured} (limit {t['limit']:g}); {t['detail']}")
    if report.one_off:
        print("\nOne-off costs:")
        print(markdown_table(benchmark.one_off_rows(report.one_off), formats=formats))
    la = report.load_average
    print(f"\nload average before {la['before'][0]:.2f}, after {la['after'][0]:.2f} (1 min); "
          f"BLAS threads {report.machine['blas_threads']}; wall time {report.wall_time_s:.1f} s")


def _pinned_child(args) -> int:
    """Run this ``bench`` again with BLAS pinned to one thread and return its exit status.

    Ctrl-C reaches the child too (one process group), which prints the one line: here it is
    given two seconds to do so, then forwarded (an interrupt sent to this process alone).
    """
    env = dict(os.environ, **{v: "1" for v in machine.BLAS_THREAD_VARS})
    with subprocess.Popen([sys.executable, "-m", "cmdlib", "bench", *argv(args)], env=env) as child:
        try:
            return child.wait()
        except KeyboardInterrupt:
            previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
            try:
                child.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                child.send_signal(signal.SIGINT)
                child.wait()
            finally:
                signal.signal(signal.SIGINT, previous)
            if child.returncode != EXIT_INTERRUPTED:  # the child died before it could answer
                print("cmdlib bench: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED


def run(args) -> int:
    """Runner of ``python -m cmdlib bench``: 0, or 1 if a case or a solve failed; :class:`CLIError` for
    ``--report`` with ``--no-report``, a value given twice, or an output path that cannot be written."""
    if args.report is not None and args.no_report:
        raise CLIError("--report and --no-report exclude each other")
    for option, values in (("--nc", args.nc), ("--backends", args.backends), ("--scenarios", args.scenarios)):
        if values is not None and len(set(values)) != len(values):
            raise CLIError(f"{option} lists a value twice: {' '.join(map(str, values))}")
    check_output_file(args.report, "--report")
    check_output_file(args.json, "--json")
    if not args.no_pin and not machine.blas_pinned_by_environment():
        return _pinned_child(args)
    config = config_from_args(args)
    report = benchmark.run_benchmark(config, log=lambda s: print(s, file=sys.stderr, flush=True))
    _print_report(report)
    if args.report is not None:
        print(f"wrote {report.write(args.report)}")
    if args.json is not None:
        print(f"wrote {report.write_records(args.json)}")
    for e in report.errors:
        print(f"cmdlib bench: error: {e}", file=sys.stderr)
    failed = report.errors or any(r["n_failed"] for r in report.records)
    return EXIT_FAILED_CHECK if failed else EXIT_OK
