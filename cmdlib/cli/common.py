"""What every subcommand shares: the one-line error parser, argument types, output checks, exit codes.

Library code raises ``ValueError`` / ``TypeError`` (or a named exception) for bad input; the
command line turns each into one line ``cmdlib <command>: error: <message>`` on stderr and
exit status :data:`EXIT_USAGE`.  Output paths are checked by :func:`check_output_file` and
:func:`check_output_dir` before any computation starts, so a bad path never costs a run.
Every command that maps work over an executor takes the same ``--scheduler`` / ``--workers``
options (:func:`add_executor_arguments`, :func:`executor_from_args`).
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from cmdlib.analysis.executors import ENV_SCHEDULER, LOCAL, make_executor

__all__ = ["CLIError", "ArgumentParser", "positive_int", "bounded_int", "finite_float", "check_output_file",
           "check_output_dir", "parse_assignments", "add_executor_arguments", "executor_from_args", "EXIT_OK",
           "EXIT_FAILED_CHECK", "EXIT_USAGE", "EXIT_FELL", "EXIT_INTERRUPTED"]

#: Exit statuses of every subcommand.
EXIT_OK = 0
#: The run finished and its files are written, but a hard check failed (e.g. the torque limit).
EXIT_FAILED_CHECK = 1
#: Bad arguments or input: one line on stderr, nothing computed.
EXIT_USAGE = 2
#: The closed loop fell (|theta_p| past its physical limit or a non-finite state) or never
#: recovered from an infeasible QP; the files are written and say so.
EXIT_FELL = 3
#: Interrupted (SIGINT); no output file is left half-written.
EXIT_INTERRUPTED = 130


class CLIError(Exception):
    """A usage error found by a runner: printed as one line, exit status :data:`EXIT_USAGE`."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are a single line on stderr (exit 2).

    argparse prints the usage block before the message; here only
    ``"<prog>: error: <message> (see --help)"`` is printed, so a batch log keeps one line
    per failure.
    """

    def error(self, message):
        """Print ``"<prog>: error: <message> (see --help)"`` on one line and exit with 2."""
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def bounded_int(minimum: int = 1, maximum: int | None = None):
    """argparse type: an integer in ``[minimum, maximum]``.

    Parameters
    ----------
    minimum, maximum : int
        Inclusive bounds (``maximum=None``: no upper bound).
    """
    span = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"

    def parse(text: str) -> int:
        """Parse ``text`` as an integer within the bounds, else raise ``ArgumentTypeError``."""
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer {span}, got {text!r}") from None
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"must be an integer {span}, got {text!r}")
        return value

    parse.__name__ = "integer"
    return parse


#: argparse type: an integer >= 1.
positive_int = bounded_int(1)


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def _writable_dir(directory: Path, option: str) -> None:
    probe = directory
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise CLIError(f"{option} {directory}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise CLIError(f"{option} {directory}: {probe} is not writable")


def check_output_file(path: Path | None, option: str) -> None:
    """Raise :class:`CLIError` unless ``path`` can be written as a file (checked before any work).

    Parameters
    ----------
    path : Path or None
        The output file (None: nothing to check).
    option : str
        The option's name for the message, e.g. ``"--json"``.
    """
    if path is None:
        return
    path = Path(path)
    if path.is_dir():
        raise CLIError(f"{option} {path}: is a directory, expected a file")
    _writable_dir(path.parent if str(path.parent) else Path("."), option)


def check_output_dir(path: Path, option: str = "--out") -> None:
    """Raise :class:`CLIError` unless ``path`` is, or can be created as, a writable directory."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CLIError(f"{option} {path}: is a file, expected a directory")
    _writable_dir(path, option)


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--scheduler ADDRESS`` and ``--workers N`` (where the work runs) to ``parser``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser; read the options back with :func:`executor_from_args`.
    """
    group = parser.add_argument_group("where the work runs")
    group.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help=f"run on the Dask scheduler at ADDRESS (tcp://HOST:PORT), or {LOCAL!r} for a local "
                            f"Dask cluster of --workers processes (default: ${ENV_SCHEDULER} when neither "
                            "option is given, else a local process pool; needs cmdlib[dask])")
    group.add_argument("--workers", type=positive_int, default=None, metavar="N",
                       help="worker processes on this machine (default: all cores; 1 = serial in this process)")


def executor_from_args(args: argparse.Namespace):
    """The executor of ``--scheduler`` / ``--workers`` (options of :func:`add_executor_arguments`),
    as the context manager of :func:`cmdlib.analysis.executors.make_executor` (an unreachable
    scheduler raises its one-line ``SchedulerError`` on entering).

    Raises
    ------
    CLIError
        A malformed address, ``--workers`` with an address, or Dask not installed.
    """
    try:
        return make_executor(args.scheduler, args.workers)
    except (ValueError, ModuleNotFoundError) as exc:
        raise CLIError(str(exc)) from None


def parse_assignments(items, option: str, names) -> dict:
    """Parse repeated ``NAME=VALUE`` options (``--through``, ``--x0``) into ``{name: value}``.

    ``option`` names the option in the messages (``"--x0"``), ``names`` are the accepted names.

    Raises
    ------
    CLIError
        For a malformed item, an unknown name, a non-finite value or a name given twice.
    """
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        name = name.strip()
        if not sep:
            raise CLIError(f"{option} must look like STATE=VALUE, got {item!r}")
        try:
            number = float(value)
        except ValueError:
            raise CLIError(f"{option} {item!r}: {value!r} is not a number") from None
        if name not in names:
            raise CLIError(f"{option} {item!r}: state must be one of {', '.join(names)}")
        if not math.isfinite(number):
            raise CLIError(f"{option} {item!r}: value must be finite")
        if name in out:
            raise CLIError(f"{option} sets {name} twice ({name}={out[name]:g} and {item!r})")
        out[name] = number
    return out
