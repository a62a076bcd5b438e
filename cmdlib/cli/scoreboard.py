"""``scoreboard [--json FILE] [--repeats N]``: every numeric claim of the paper beside cmdlib's value.

:func:`cmdlib.analysis.scoreboard.compute_scoreboard` with the causes of
:func:`cmdlib.analysis.attribution.claim_causes`; prints the table and, with ``--json``, writes
``{"claims": [{"key", "claim", "paper", "measured", "paper_value", "measured_value", "tolerance",
"verdict", "note", "cause"}, ...], "counts": {verdict: n}}`` atomically (keep these names). The
output path is checked before the (minutes-long) computation.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cmdlib.analysis import attribution, scoreboard
from cmdlib.cli.common import EXIT_OK, check_output_file, positive_int
from cmdlib.report import markdown_table, write_json

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> None:
    """Register the ``scoreboard`` subcommand."""
    p = subparsers.add_parser(
        "scoreboard", help="recompute every numeric claim of the paper beside cmdlib's value",
        description="Recompute the paper's numeric claims (cmdlib.paper.CLAIMS) and print them as a table; "
                    "--json also writes them with the paper's value, tolerance and verdict.")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the claims as JSON")
    p.add_argument("--repeats", type=positive_int, default=3,
                   help="repeated closed loops for the execution-time claims (default 3)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Compute the scoreboard with its causes, print it, optionally write the JSON; returns 0."""
    check_output_file(args.json, "--json")
    claims = scoreboard.compute_scoreboard(repeats=args.repeats, progress=sys.stderr.isatty())
    claims = scoreboard.with_causes(claims, attribution.claim_causes())
    print(markdown_table(scoreboard.table_rows(claims)))
    if args.json is not None:
        write_json(args.json, scoreboard.scoreboard_report(claims))
    return EXIT_OK
