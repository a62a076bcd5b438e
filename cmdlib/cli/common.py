"""What every subcommand shares: the one-line error parser, argument types, output checks, exit codes.

Library code raises ``ValueError`` / ``TypeError`` (or a named exception) for bad input; the
command line turns each into one line ``cmdlib <command>: error: <message>`` on stderr and
exit status :data:`EXIT_USAGE`.  Output paths are checked by :func:`check_output_file` and
:func:`check_output_dir` before any computation starts, so a bad path never costs a run.
Every command that maps work over an executor takes the same ``--scheduler`` / ``--workers``
options (:func:`add_executor_arguments`, :func:`executor_from_args`).

Parsing imports nothing heavy (not even numpy), so that ``--help`` and every argument error
answer at once: the library is reached through :func:`cmdlib.lazy.module`
stand-ins, and the names the parsers accept (scenarios, QP backends, states, the horizon bound)
are spelled below; ``tests/test_cli.py`` checks each against the library, so they cannot drift.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from cmdlib import lazy

__all__ = ["CLIError", "ArgumentParser", "positive_int", "bounded_int", "finite_float", "positive_float", "excerpt",
           "output_path", "check_output_file", "check_output_dir", "parse_assignments", "add_executor_arguments",
           "executor_from_args", "EXIT_OK", "EXIT_FAILED_CHECK", "EXIT_USAGE", "EXIT_FELL", "EXIT_INTERRUPTED",
           "SCENARIO_NAMES", "HEADING_SCENARIOS", "BACKENDS", "STATE_NAMES", "TWIP_STATE_NAMES", "scenario_states",
           "MAX_N_C", "INPUT_LIMIT_TOL"]

executors = lazy.module("cmdlib.analysis.executors")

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

# The library's names the parsers accept (see the module docstring; each comment names the source).
#: ``tuple(cmdlib.closedloop.SCENARIOS)``, in its order.
SCENARIO_NAMES = ("step-y", "step-x", "step-phi", "disturbance-vy", "regulation-vy1", "figure8", "figure8-nc28",
                  "heading-step", "twip-step-forward", "twip-step-heading")
#: The scenarios of the heading-aware controller (``SCENARIOS[name].heading_aware``): they take the
#: heading option ``phi`` and need the nonlinear plant.
HEADING_SCENARIOS = ("heading-step",)
#: ``cmdlib.qp.BACKENDS``.
BACKENDS = ("daqp", "daqp-cold", "clarabel", "cvxpy-clarabel")
#: ``cmdlib.model.STATE_NAMES`` and ``cmdlib.model.twip.TWIP_STATE_NAMES``.
STATE_NAMES = ("x", "y", "phi", "theta_p", "v_x", "v_y", "phi_dot", "theta_p_dot")
TWIP_STATE_NAMES = ("x", "y", "phi", "theta_p", "v", "phi_dot", "theta_p_dot")
#: ``cmdlib.controller.settings.MAX_N_C``: the largest control horizon.
MAX_N_C = 200
#: ``cmdlib.controller.INPUT_LIMIT_TOL``: torque excess (N m) before the clip that fails a run.
INPUT_LIMIT_TOL = 1e-9
#: ``cmdlib.analysis.campaign.PLANTS``, ``MAX_RUNS`` and ``MAX_DURATION`` (s): the campaign's plants,
#: and the bounds of the randomised runs' count and length (campaign and Monte Carlo).
CAMPAIGN_PLANTS = ("nonlinear", "experiment")
MAX_RUNS = 10**6
MAX_DURATION = 600.0
#: ``cmdlib.export.SETTINGS_NAMES``, ``tuple(cmdlib.export.PARAMS)`` and ``cmdlib.export.PRECISIONS``.
EXPORT_SETTINGS = ("paper", "fig5", "fig6")
EXPORT_PARAMS = ("table1", "prototype")
EXPORT_PRECISIONS = ("double", "single")


def scenario_states(name: str) -> tuple:
    """The state names of scenario ``name`` (``SCENARIOS[name].model.state_names``, the CMD's by default)."""
    return TWIP_STATE_NAMES if name.startswith("twip-") else STATE_NAMES


class CLIError(Exception):
    """A usage error found by a runner: printed as one line, exit status :data:`EXIT_USAGE`."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are a single line on stderr (exit 2), without argparse's
    usage block, so a batch log keeps one line per failure."""

    def error(self, message):
        """Print ``"<prog>: error: <message> (see --help)"`` on one line and exit with 2."""
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def excerpt(text: str, limit: int = 40) -> str:
    """``repr`` of ``text``, cut to ``limit`` characters (an error line stays one short line)."""
    return repr(text) if len(text) <= limit else repr(text[:limit]) + f"... ({len(text)} characters)"


def bounded_int(minimum: int = 1, maximum: int | None = None):
    """argparse type: an integer in ``[minimum, maximum]`` (``maximum=None``: no upper bound)."""
    span = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"

    def parse(text: str) -> int:
        """Parse ``text`` as an integer within the bounds, else raise ``ArgumentTypeError``."""
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"must be an integer {span}, got {excerpt(text)}")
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
        raise argparse.ArgumentTypeError(f"must be a number, got {excerpt(text)}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {excerpt(text)}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite_float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {excerpt(text)}")
    return value


def output_path(text: str) -> Path:
    """argparse type of an output option: a non-empty path (``--out ""`` would mean the current directory)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"must be a file or directory path, got {excerpt(text)}")
    if "\0" in text:
        raise argparse.ArgumentTypeError(f"must not contain a NUL character, got {excerpt(text)}")
    return Path(text)


def _writable_dir(directory: Path, option: str) -> None:
    probe = directory
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise CLIError(f"{option} {directory}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise CLIError(f"{option} {directory}: {probe} is not writable")


def check_output_file(path: Path | None, option: str) -> None:
    """Raise :class:`CLIError`, naming ``option`` (``"--json"``), unless ``path`` (None: nothing to check)
    can be written as a file (checked before any work)."""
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
    """Add ``--scheduler ADDRESS`` and ``--workers N`` (where the work runs) to the subcommand's ``parser``;
    read them back with :func:`executor_from_args`."""
    group = parser.add_argument_group("where the work runs")
    group.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help=f"run on the Dask scheduler at ADDRESS (tcp://HOST:PORT), or {executors.LOCAL!r} for a "
                            f"local Dask cluster of --workers processes (default: ${executors.ENV_SCHEDULER} when "
                            "neither option is given, else a local process pool; needs cmdlib[dask])")
    group.add_argument("--workers", type=positive_int, default=None, metavar="N",
                       help="worker processes on this machine (default: all cores; 1 = serial in this process)")


def executor_from_args(args: argparse.Namespace):
    """The executor of ``--scheduler`` / ``--workers`` (options of :func:`add_executor_arguments`), as the
    context manager of :func:`cmdlib.analysis.executors.make_executor` (an unreachable scheduler raises its
    one-line ``SchedulerError`` on entering); CLIError for a malformed address, ``--workers`` with an
    address, or Dask not installed."""
    try:
        return executors.make_executor(args.scheduler, args.workers)
    except (ValueError, ModuleNotFoundError) as exc:
        raise CLIError(str(exc)) from None


def parse_assignments(items, option: str, names) -> dict:
    """Parse repeated ``NAME=VALUE`` options (``option``: ``--through``, ``--x0``) into ``{name: value}``,
    the names among ``names``; CLIError for a malformed item, an unknown name, a non-finite value or a
    name given twice."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        name, shown = name.strip(), excerpt(str(item))
        if not sep:
            raise CLIError(f"{option} must look like STATE=VALUE, got {shown}")
        try:
            number = float(value)
        except ValueError:
            raise CLIError(f"{option} {shown}: {excerpt(value)} is not a number") from None
        if name not in names:
            raise CLIError(f"{option} {shown}: state must be one of {', '.join(names)}")
        if not math.isfinite(number):
            raise CLIError(f"{option} {shown}: value must be finite")
        if name in out:
            raise CLIError(f"{option} sets {name} twice ({name}={out[name]:g} and {shown})")
        out[name] = number
    return out
