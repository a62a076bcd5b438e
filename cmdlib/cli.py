"""Command line of the workbench: ``python -m cmdlib <command> ...``.

Commands
--------
``simulate SCENARIO [--nc N] [--backend B] [--plant nonlinear|linear] [--no-preview] [--csv]
--out DIR``
    Run a named scenario of :mod:`cmdlib.scenarios` and write ``DIR/timeseries.npz`` (arrays
    ``t`` (N,), ``x`` (N, 8) in the paper's state order, ``u`` (N, 4), ``ref`` (N, 3) at the
    controller instants, plus ``c0``, ``c_inf``, ``slack``, ``J``, ``solve_time``,
    ``step_time``, ``iterations``, ``status``, ``success``, ``in_mas``, ``safe_action``,
    ``clipped``, ``x_end`` and ``settings_json``) and ``DIR/summary.json`` (the measured
    figures of :meth:`cmdlib.simulate.SimulationResult.summary` plus ``paper``, the values the
    paper reports). Outside checks read these names: keep them. Exit status 0; 1 if the
    hard torque limit was exceeded by more than 1e-9 N m (the files are still written).
``section --settings fig5|fig6 --nc N [--through STATE=VALUE ...] [--slack free|zero] --json FILE``
    The exact MCAS cross-section over (v_y, theta_p) of Fig 5/6 (:mod:`cmdlib.feasibility`):
    writes ``{"vertices": [[v_y, theta_p], ...], ...report}`` (keep these names).
``cache rebuild [--missing-only] [--workers N]``
    Recompute the cached sweeps (every function in :data:`CACHE_REBUILDERS`); ``make cache``.
``bench [--quick] [--json FILE] [--nc N ...] [--backends B ...] [--scenarios S ...]``
    Time the whole control step per QP backend on the paper's scenarios (:mod:`cmdlib.bench`),
    print the table with the ratios to ``cvxpy-clarabel``, write the report to
    ``data/benchmarks/bench-<quick|full>.json`` and, with ``--json``, the list of records
    ``{"scenario", "nc", "backend", "median_ms", "p99_ms", "max_ms", ...}`` (keep these names).

Errors
------
A bad command, scenario name or option prints one line ``cmdlib <command>: error: ...``
(argparse's message, which lists the valid choices) to stderr and exits with status 2.

Adding a subcommand
-------------------
Each subcommand is one registrar function ``_add_<name>(subparsers)`` that creates its
parser with ``subparsers.add_parser("<name>", help=..., description=...)``, declares its
arguments, and sets ``parser.set_defaults(func=<runner>)``; the runner takes the parsed
``argparse.Namespace`` and returns the exit status (``int``). Append the registrar to
:data:`SUBCOMMANDS`; ``python -m cmdlib --help`` then lists the command. Import heavy modules
inside the runner, not at the top of this file, so ``--help`` stays fast. Example::

    def _add_bench(subparsers):
        p = subparsers.add_parser("bench", help="time the QP backends")
        p.add_argument("--nc", type=positive_int, default=10)
        p.set_defaults(func=_run_bench)

    def _run_bench(args) -> int:
        from cmdlib import qp
        ...
        return 0

    SUBCOMMANDS = (_add_simulate, _add_bench)

Raise :class:`CLIError` in a runner for a usage problem found late (exits 2 with one line).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["ArgumentParser", "CLIError", "SUBCOMMANDS", "build_parser", "main", "positive_int", "backend_names"]

#: Torque-limit excess (N m) above which ``simulate`` exits with status 1.
INPUT_LIMIT_TOL = 1e-9


class CLIError(Exception):
    """A usage error detected by a runner: printed as one line, exit status 2."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are a single line on stderr (exit 2).

    argparse prints the usage block before the message; here only
    ``"<prog>: error: <message>"`` is printed (the message of an invalid choice lists the
    valid ones), followed by nothing else, so a batch log keeps one line per failure.
    """

    def error(self, message):
        """Print ``"<prog>: error: <message> (see --help)"`` on one line and exit with 2."""
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def backend_names() -> tuple:
    """QP backends accepted by :class:`cmdlib.controller.DualModeMPC`.

    Returns
    -------
    tuple of str
        From :mod:`cmdlib.qp` when it lists them, else the documented set.
    """
    try:
        from cmdlib import qp
    except ImportError:
        qp = None
    for name in ("BACKENDS", "BACKEND_NAMES", "backends"):
        names = getattr(qp, name, None)
        if names is not None:
            names = names() if callable(names) else names
            return tuple(names)
    return ("daqp", "daqp-cold", "clarabel", "cvxpy-clarabel")


# ---------------------------------------------------------------------------
# simulate
# ---------------------------------------------------------------------------
def _add_simulate(subparsers) -> None:
    from cmdlib.scenarios import SCENARIOS

    listing = "\n".join(f"  {name:<16s} {sc.description}" for name, sc in SCENARIOS.items())
    p = subparsers.add_parser(
        "simulate",
        help="run a named closed-loop scenario and write timeseries.npz and summary.json",
        description="Run a Section IV scenario on the nonlinear (or linear) plant.",
        epilog=f"scenarios:\n{listing}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", metavar="SCENARIO", choices=tuple(SCENARIOS), help="scenario name (listed below)")
    p.add_argument("--nc", type=positive_int, default=None, metavar="N", help="control horizon n_c = n_r (default: the scenario's)")
    p.add_argument("--backend", default="daqp", choices=backend_names(), help="QP backend (default: daqp)")
    p.add_argument("--plant", default="nonlinear", choices=("nonlinear", "linear"), help="plant model (default: nonlinear)")
    p.add_argument("--no-preview", action="store_true", help="give the controller a constant preview r_{k+1}")
    p.add_argument("--csv", action="store_true", help="also write DIR/timeseries.csv")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory (created)")
    p.set_defaults(func=_run_simulate)


def _run_simulate(args) -> int:
    from cmdlib.scenarios import get_scenario, run_scenario

    sc = get_scenario(args.scenario)
    result = run_scenario(
        args.scenario,
        n_c=args.nc,
        backend=args.backend,
        plant=args.plant,
        preview=not args.no_preview,
        progress=args.progress,
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result.to_npz(out / "timeseries.npz")
    if args.csv:
        result.to_csv(out / "timeseries.csv")
    summary = result.summary()
    summary["figure"] = sc.figure
    summary["description"] = sc.description
    summary["paper"] = dict(sc.paper)
    with open(out / "summary.json", "w") as fh:
        json.dump(summary, fh, indent=2, sort_keys=False, allow_nan=False)
        fh.write("\n")
    viol = summary["input_violation"]
    print(
        f"{args.scenario}: {summary['n_samples']} steps, max |tau| = {summary['max_abs_input']:.6g} N m, "
        f"final error = {summary['final_tracking_error']}, MAS entry = {summary['mas_entry_time']} s, "
        f"step time median/max = {1e3 * summary['step_time_median']:.3f}/{1e3 * summary['step_time_max']:.3f} ms; "
        f"wrote {out / 'timeseries.npz'} and {out / 'summary.json'}"
    )
    if viol > INPUT_LIMIT_TOL:
        print(f"cmdlib simulate: error: torque limit exceeded by {viol:.3g} N m", file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------------------
# bench (options and runner live in cmdlib.bench)
# ---------------------------------------------------------------------------
def _add_bench(subparsers) -> None:
    from cmdlib import bench

    p = subparsers.add_parser(
        "bench",
        help="time the whole control step per QP backend on the paper's scenarios (JSON + table)",
        description="Real-time benchmark of the controller (issue 5); see cmdlib.bench.",
    )
    bench.add_arguments(p)
    p.set_defaults(func=_run_bench)


def _run_bench(args) -> int:
    from cmdlib import bench

    return bench.run_cli(args)


# ---------------------------------------------------------------------------
# section (the work is done by cmdlib.feasibility.run_section_cli)
# ---------------------------------------------------------------------------
def _add_section(subparsers) -> None:
    p = subparsers.add_parser(
        "section",
        help="exact MCAS cross-section over (v_y, theta_p) of Fig 5/6 as JSON vertices",
        description="Cross-section of the MCAS of Sections III-D/III-H (Figs 5-6); see cmdlib.feasibility. "
                    'Writes {"vertices": [[v_y, theta_p], ...], ...report}.',
    )
    p.add_argument("--settings", required=True, choices=("fig5", "fig6"), help="controller settings of the figure")
    p.add_argument("--nc", type=positive_int, required=True, metavar="N", help="control horizon n_c")
    p.add_argument("--through", action="append", default=[], metavar="STATE=VALUE",
                   help="fix another state (repeatable), e.g. theta_p_dot=4; others are 0")
    p.add_argument("--slack", default="free", choices=("free", "zero"),
                   help="free slacks (the figures; default) or slacks fixed at zero (hard outputs)")
    p.add_argument("--tol", type=float, default=1e-4, help="polygon tolerance in units of the expected set (default 1e-4)")
    p.add_argument("--json", required=True, type=Path, metavar="FILE", help="output file")
    p.set_defaults(func=_run_section)


def _run_section(args) -> int:
    from cmdlib import feasibility

    return feasibility.run_section_cli(args)


# ---------------------------------------------------------------------------
# montecarlo (options and runner live in cmdlib.experiment)
# ---------------------------------------------------------------------------
def _add_montecarlo(subparsers) -> None:
    p = subparsers.add_parser(
        "montecarlo",
        help="seeded Monte Carlo over parameter mismatch and noise on the experiment-like plant (cached)",
        description="Robustness study of Section V (issue 6); see cmdlib.experiment. Prints the table "
                    "per mismatch level; --json writes it with every run.",
    )
    from cmdlib import experiment

    experiment.add_montecarlo_arguments(p)
    p.set_defaults(func=_run_montecarlo)


def _run_montecarlo(args) -> int:
    from cmdlib import experiment

    return experiment.run_montecarlo_cli(args)


# ---------------------------------------------------------------------------
# scoreboard
# ---------------------------------------------------------------------------
def _add_scoreboard(subparsers) -> None:
    p = subparsers.add_parser(
        "scoreboard", help="recompute every numeric claim of the paper beside cmdlib's value",
        description="Recompute the paper's numeric claims (cmdlib.scoreboard) and print them as a "
                    "table; --json also writes them with the paper's value, tolerance and verdict.")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the claims as JSON")
    p.add_argument("--repeats", type=positive_int, default=3,
                   help="repeated closed loops for the execution-time claims (default 3)")
    p.set_defaults(func=_run_scoreboard)


def _run_scoreboard(args) -> int:
    from cmdlib import scoreboard

    claims = scoreboard.compute_scoreboard(repeats=args.repeats, progress=sys.stderr.isatty())
    print(scoreboard.scoreboard_markdown(claims))
    if args.json is not None:
        scoreboard.write_json(claims, args.json)
    return 0


# ---------------------------------------------------------------------------
# cache (rebuild the on-disk caches; ``make cache``)
# ---------------------------------------------------------------------------
#: ``"module:function"`` of every cache rebuild function; each takes keyword arguments
#: ``max_workers``, ``progress`` and ``refresh`` and returns a JSON-able summary.
CACHE_REBUILDERS = ("cmdlib.feasibility:rebuild_cache", "cmdlib.experiment:rebuild_cache")


def _add_cache(subparsers) -> None:
    p = subparsers.add_parser(
        "cache", help="rebuild the on-disk result caches under data/cache (make cache)",
        description="Recompute the cached sweeps of the notebooks: " + ", ".join(CACHE_REBUILDERS) + ".")
    p.add_argument("action", choices=("rebuild",), help="rebuild: recompute and overwrite every cached result")
    p.add_argument("--missing-only", action="store_true", help="only compute results that are not cached yet")
    p.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="worker processes (default: all cores)")
    p.set_defaults(func=_run_cache)


def _run_cache(args) -> int:
    import importlib

    for spec in CACHE_REBUILDERS:
        module, _, name = spec.partition(":")
        rebuild = getattr(importlib.import_module(module), name)
        summary = rebuild(max_workers=args.workers, progress=sys.stderr.isatty(), refresh=not args.missing_only)
        print(f"{spec}: {json.dumps(summary, default=str)}")
    return 0


#: Subcommand registrars, in the order ``--help`` lists them (see the module docstring).
SUBCOMMANDS = (_add_simulate, _add_bench, _add_section, _add_montecarlo, _add_scoreboard, _add_cache)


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
    for register in SUBCOMMANDS:
        register(subparsers)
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
        Exit status: 0 success, 1 a run finished but failed a hard check, 2 usage error.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    try:
        return int(args.func(args) or 0)
    except CLIError as exc:
        print(f"cmdlib {args.command}: error: {exc}", file=sys.stderr)
        return 2
