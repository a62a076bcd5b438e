"""``scoreboard [--json FILE] [--repeats N]``: every numeric claim of the paper beside cmdlib's value.

Recomputes :data:`cmdlib.paper.CLAIMS` with :func:`cmdlib.analysis.scoreboard.compute_scoreboard`,
prints the table and, with ``--json``, writes ``{"claims": [{"key", "claim", "paper",
"measured", "paper_value", "measured_value", "tolerance", "verdict", "note"}, ...],
"counts": {verdict: n}}`` atomically (keep these names).  The output path is checked before
the (minutes-long) computation.
"""

from __future__ import annotations

import sys

from cmdlib import lazy
from cmdlib.cli.common import EXIT_OK, bounded_int, check_output_file, output_path

__all__ = ["add_parser", "run", "MAX_REPEATS"]

scoreboard = lazy.module("cmdlib.analysis.scoreboard")
attribution = lazy.module("cmdlib.analysis.attribution")
report = lazy.module("cmdlib.report")

#: Most repeated closed loops ``--repeats`` asks for (each repeat replays every timed scenario).
MAX_REPEATS = 100


def add_parser(subparsers) -> None:
    """Register the ``scoreboard`` subcommand."""
    p = subparsers.add_parser(
        "scoreboard",
        description="Recompute the paper's numeric claims (cmdlib.paper.CLAIMS) and print them as a table; "
                    "--json also writes them with the paper's value, tolerance and verdict.")
    p.add_argument("--json", type=output_path, default=None, metavar="FILE", help="write the claims as JSON")
    p.add_argument("--repeats", type=bounded_int(1, MAX_REPEATS), default=3,
                   help=f"repeated closed loops for the execution-time claims, at most {MAX_REPEATS} (default 3)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Compute the scoreboard, print it, optionally write the JSON; returns 0."""
    check_output_file(args.json, "--json")
    claims = scoreboard.compute_scoreboard(repeats=args.repeats, progress=sys.stderr.isatty())
    claims = scoreboard.with_causes(claims, attribution.claim_causes())
    print(report.markdown_table(scoreboard.table_rows(claims)))
    if args.json is not None:
        report.write_json(args.json, scoreboard.scoreboard_report(claims))
    return EXIT_OK
