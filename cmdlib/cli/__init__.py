"""Command line of the workbench: ``python -m cmdlib <command> ...`` (argparse only).

Each subcommand is one module of this package with ``add_parser(subparsers)``, which declares
its options, and ``run(args) -> int``, which calls the library and writes the outputs.  The
computations live in the library; this package parses, checks output paths before any work,
and turns library errors into one line on stderr.

Exit statuses (:mod:`cmdlib.cli.common`): 0 success; 1 a run finished but failed a hard check
(files written); 2 bad arguments or input (one line on stderr); 3 the closed loop fell or never
recovered from an infeasible QP (files written); 130 interrupted.

Adding a subcommand: write ``cmdlib/cli/<name>.py`` with ``add_parser`` and ``run`` and append
the module to :data:`SUBCOMMANDS`.
"""

from __future__ import annotations

import sys

from cmdlib.cli import bench, cache, campaign, certify, export, montecarlo, navigate, scoreboard, section, simulate
from cmdlib.cli.common import EXIT_INTERRUPTED, EXIT_USAGE, ArgumentParser, CLIError, positive_int  # noqa: F401

__all__ = ["SUBCOMMANDS", "build_parser", "main"]

#: Subcommand modules, in the order ``--help`` lists them.
SUBCOMMANDS = (simulate, section, bench, montecarlo, campaign, scoreboard, cache, navigate, certify, export)

#: Exceptions a run reports as one line with exit status 2 (bad input, found by the library).
USAGE_ERRORS = (CLIError, ValueError, TypeError)


def build_parser() -> ArgumentParser:
    """The top-level parser with every subcommand of :data:`SUBCOMMANDS`.

    Returns
    -------
    ArgumentParser
    """
    parser = ArgumentParser(
        prog="cmdlib",
        description="Dual-mode MPC workbench for the Collinear Mecanum Drive (Watson et al. 2019).",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in SUBCOMMANDS:
        module.add_parser(subparsers)
    return parser


def main(argv=None) -> int:
    """Entry point of ``python -m cmdlib``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status (see the module docstring).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    try:
        return int(args.func(args) or 0)
    except USAGE_ERRORS as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"cmdlib {args.command}: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"cmdlib {args.command}: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "),
              file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"cmdlib {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
