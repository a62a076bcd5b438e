"""``montecarlo [--runs N] [--levels PCT ...] [--noise-scales K ...] [--scenario S] [--duration T]
[--seed N] [--scheduler ADDRESS] [--workers N] [--refresh | --no-cache] [--no-progress] [--json FILE]``.

The seeded Monte Carlo of Section V (:func:`cmdlib.analysis.montecarlo.monte_carlo`): prints the
table per mismatch level and noise scale and, with ``--json``, writes ``{"table": [...],
"runs": [...], "n_computed", "wall_time_s", "executor"}`` atomically (keep these names).
Arguments and the output path are checked before any run.  Exit status 1 if the controller's
input exceeded the torque limit by more than :data:`~cmdlib.controller.INPUT_LIMIT_TOL` before
the safety clip in some run.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cmdlib import lazy
from cmdlib.cli.common import (EXIT_FAILED_CHECK, EXIT_OK, MAX_DURATION, MAX_RUNS, SCENARIO_NAMES, CLIError,
                               add_executor_arguments, bounded_int, check_output_file, executor_from_args,
                               finite_float)

montecarlo = lazy.module("cmdlib.analysis.montecarlo")
report = lazy.module("cmdlib.report")

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> None:
    """Register the ``montecarlo`` subcommand."""
    p = subparsers.add_parser(
        "montecarlo",
        description="Robustness study of Section V; see cmdlib.analysis.montecarlo. Prints the table "
                    "per mismatch level; --json writes it with every run.",
    )
    p.add_argument("--runs", type=bounded_int(1, MAX_RUNS), default=20, metavar="N",
                   help=f"runs per level, at most {MAX_RUNS} (default 20)")
    p.add_argument("--levels", type=finite_float, nargs="+", default=[0.0, 10.0, 20.0, 30.0, 40.0], metavar="PCT",
                   help="parameter mismatch half-widths in percent (default 0 10 20 30 40)")
    p.add_argument("--noise-scales", type=finite_float, nargs="+", default=[1.0], metavar="K",
                   help="multipliers of the default measurement noise (default 1)")
    p.add_argument("--scenario", default="step-y", choices=SCENARIO_NAMES, help="scenario (default step-y)")
    p.add_argument("--duration", type=finite_float, default=6.0,
                   help=f"run length in s, at most {MAX_DURATION:g} (default 6)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--refresh", action="store_true", help="recompute cached runs")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the table and every run as JSON")
    add_executor_arguments(p)
    p.set_defaults(func=run)


def _check(args) -> None:
    """Raise :class:`CLIError` for arguments the parser cannot check alone."""
    if args.refresh and args.no_cache:
        raise CLIError("--refresh and --no-cache exclude each other (--refresh rewrites the cache)")
    if any(not (0 <= lev < 100) for lev in args.levels):
        raise CLIError(f"--levels must be percentages in [0, 100), got {args.levels}")
    if any(ns < 0 for ns in args.noise_scales):
        raise CLIError(f"--noise-scales must be >= 0, got {args.noise_scales}")
    if not (0 < args.duration <= MAX_DURATION):
        raise CLIError(f"--duration must be in (0, {MAX_DURATION:g}] s, got {args.duration:g}")
    if args.seed < 0:
        raise CLIError(f"--seed must be >= 0, got {args.seed}")
    check_output_file(args.json, "--json")


def run(args) -> int:
    """Run the study, print its table, optionally write the JSON; 0, or 1 if a run's input exceeded the
    torque limit before the safety clip (module docstring)."""
    _check(args)
    with executor_from_args(args) as executor:
        study = montecarlo.monte_carlo(args.levels, args.runs, noise_scales=args.noise_scales, seed=args.seed,
                            executor=executor, progress=not args.no_progress, cache=not args.no_cache,
                            refresh=args.refresh, scenario=args.scenario, duration=args.duration)
    print(study.to_markdown())
    print(f"{len(study.results)} runs ({study.n_computed} computed, the rest cached) in {study.wall_time_s:.1f} s "
          f"on {study.executor}")
    if args.json is not None:
        report.write_json(args.json, study.to_json())
        print(f"wrote {args.json}")
    worst, n_runs = study.input_violation()
    if n_runs:
        print(f"cmdlib montecarlo: error: the controller's input exceeded the torque limit by {worst:.3g} N m "
              f"before the safety clip ({n_runs} runs)", file=sys.stderr)
        return EXIT_FAILED_CHECK
    return EXIT_OK
