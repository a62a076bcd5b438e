"""Command line of the workbench: ``python -m cmdlib <command> ...`` (argparse only).

Each subcommand is one module of this package with ``add_parser(subparsers)``, which declares
its options, and ``run(args) -> int``, which calls the library and writes the outputs.  The
computations live in the library; this package parses, checks output paths before any work,
and turns library errors into one line on stderr.

Only the module of the command given is imported (:data:`COMMANDS`, through
:func:`cmdlib.lazy.module`), and it reaches the library only when it runs, so ``--help`` and
argument errors answer without importing numpy.  An interrupt (SIGINT) at any point of
parsing or running is the line ``cmdlib <command>: interrupted`` and exit status 130.

Exit statuses (:mod:`cmdlib.cli.common`): 0 success; 1 a run finished but failed a hard check
(files written); 2 bad arguments or input (one line on stderr); 3 the closed loop fell or never
recovered from an infeasible QP (files written); 130 interrupted.

Adding a subcommand: write ``cmdlib/cli/<name>.py`` with ``add_parser`` and ``run`` and add it
to :data:`COMMANDS` with its one-line help.
"""

from __future__ import annotations

import sys

from cmdlib import lazy
from cmdlib.cli.common import EXIT_INTERRUPTED, EXIT_USAGE, ArgumentParser, CLIError

__all__ = ["COMMANDS", "build_parser", "main"]

#: Subcommand name -> (its module, the line ``--help`` lists), in the order ``--help`` lists them.
COMMANDS = {
    "simulate": (lazy.module("cmdlib.cli.simulate"),
                 "run a named closed-loop scenario and write timeseries.npz and summary.json"),
    "section": (lazy.module("cmdlib.cli.section"),
                "exact MCAS cross-section over (v_y, theta_p) of Fig 5/6 as JSON vertices"),
    "bench": (lazy.module("cmdlib.cli.bench"),
              "time the whole control step per QP backend on the paper's scenarios (table; JSON on request)"),
    "montecarlo": (lazy.module("cmdlib.cli.montecarlo"),
                   "seeded Monte Carlo over parameter mismatch and noise on the experiment-like plant (cached)"),
    "campaign": (lazy.module("cmdlib.cli.campaign"),
                 "randomised closed loops (reliability campaign): resumable, any run reproducible from its seed"),
    "scoreboard": (lazy.module("cmdlib.cli.scoreboard"),
                   "recompute every numeric claim of the paper beside cmdlib's value"),
    "cache": (lazy.module("cmdlib.cli.cache"), "rebuild the on-disk result caches under data/cache (make cache)"),
    "navigate": (lazy.module("cmdlib.cli.navigate"),
                 "plan a JSON map and drive the waypoints with the heading-aware MPC"),
    "certify": (lazy.module("cmdlib.cli.certify"),
                "worst-case QP iterations and step time over the feasible set (scenario bound)"),
    "export": (lazy.module("cmdlib.cli.export"),
               "write the controller as self-contained C (DAQP sources, data, Makefile, replay driver)"),
}

#: Exceptions a run reports as one line with exit status 2 (bad input, found by the library), as
#: are OSError, MemoryError and the exceptions the library defines (e.g. ``MASNotConverged``).
USAGE_ERRORS = (CLIError, ValueError, TypeError)


def build_parser(command: str | None = None) -> ArgumentParser:
    """The top-level parser: every command of :data:`COMMANDS`, with the options of ``command`` (built by
    the ``add_parser`` of its module); the others are listed with their help line only (not imported)."""
    parser = ArgumentParser(prog="cmdlib",
                            description="Dual-mode MPC workbench for the Collinear Mecanum Drive (Watson et al. 2019).")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_line) in COMMANDS.items():
        if name == command:
            module.add_parser(subparsers)
        else:
            subparsers.add_parser(name, help=help_line)
    return parser


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0][:500] if text else type(exc).__name__


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a ``KeyboardInterrupt`` is in the cause or context chain of ``exc``."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _run(args) -> int:
    try:
        return int(args.func(args) or 0)
    except USAGE_ERRORS as exc:
        print(f"cmdlib {args.command}: error: {_one_line(exc)}", file=sys.stderr)
    except OSError as exc:
        where = f": {exc.filename}" if exc.filename else ""
        print(f"cmdlib {args.command}: error: {exc.strerror or _one_line(exc)}{where}", file=sys.stderr)
    except MemoryError:
        print(f"cmdlib {args.command}: error: out of memory (ask for fewer samples, runs or steps)", file=sys.stderr)
    except Exception as exc:
        if _caused_by_interrupt(exc):  # a library that turned Ctrl-C into its own error (while importing)
            raise KeyboardInterrupt from None
        if not type(exc).__module__.startswith("cmdlib."):
            raise  # not an error the library names: a bug, whose traceback is wanted
        print(f"cmdlib {args.command}: error: {_one_line(exc)}", file=sys.stderr)  # MASNotConverged, ...
    return EXIT_USAGE


def main(argv=None) -> int:
    """Entry point of ``python -m cmdlib``: the exit status (module docstring) of ``argv``, the arguments
    without the program name (default ``sys.argv[1:]``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = argv[0] if argv and argv[0] in COMMANDS else None
    try:
        parser = build_parser(command)
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
            return int(exc.code or 0)
        return _run(args)
    except KeyboardInterrupt:
        print(f"cmdlib{' ' + command if command else ''}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
