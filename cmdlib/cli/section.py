"""``section --settings fig5|fig6 --nc N [--through STATE=VALUE ...] [--slack free|zero] [--tol T] --json FILE``.

The exact MCAS cross-section over (v_y, theta_p) of Fig 5/6
(:func:`cmdlib.analysis.sections.section_report`): writes
``{"vertices": [[v_y, theta_p], ...], ...report}`` (outside checks read these names: keep them).
The output path, the fixed states and the tolerance are checked before any computation.
"""

from __future__ import annotations

from collections.abc import Sequence

from cmdlib import lazy
from cmdlib.cli.common import (MAX_N_C, STATE_NAMES, CLIError, bounded_int, check_output_file, output_path,
                               parse_assignments, positive_float)

__all__ = ["add_parser", "run", "parse_through"]

sections = lazy.module("cmdlib.analysis.sections")
report = lazy.module("cmdlib.report")

#: The two states of the section (they cannot be fixed by ``--through``).
_AXES = ("v_y", "theta_p")
#: ``cmdlib.analysis.feasibility.FIGURES`` and ``SLACK_MODES`` (see :mod:`cmdlib.cli.common`).
FIGURES = ("fig5", "fig6")
SLACK_MODES = ("free", "zero")


def add_parser(subparsers) -> None:
    """Register the ``section`` subcommand."""
    p = subparsers.add_parser("section", description="Cross-section of the MCAS of Sections III-D/III-H (Figs 5-6); "
                              'see cmdlib.analysis.mcas. Writes {"vertices": [[v_y, theta_p], ...], ...report}.')
    p.add_argument("--settings", required=True, choices=FIGURES, help="controller settings of the figure")
    p.add_argument("--nc", type=bounded_int(1, MAX_N_C), required=True, metavar="N", help="control horizon n_c")
    p.add_argument("--through", action="append", default=[], metavar="STATE=VALUE",
                   help="fix another state (repeatable, once per state), e.g. theta_p_dot=4; others are 0")
    p.add_argument("--slack", default="free", choices=SLACK_MODES,
                   help="free slacks (the figures; default) or slacks fixed at zero (hard outputs)")
    p.add_argument("--tol", type=positive_float, default=1e-4,
                   help="polygon tolerance in units of the expected set, > 0 (default 1e-4)")
    p.add_argument("--json", required=True, type=output_path, metavar="FILE", help="output file")
    p.set_defaults(func=run)


def parse_through(items: Sequence[str]) -> dict:
    """Parse ``["theta_p_dot=4", ...]`` (the ``--through`` options) into ``{state: value}``; :class:`CLIError`
    for a malformed item, an unknown state, a non-finite value, a state given twice or a section axis."""
    out = parse_assignments(items, "--through", STATE_NAMES)
    for name in out:
        if name in _AXES:
            raise CLIError(f"--through cannot fix {name}, a section axis")
    return out


def run(args) -> int:
    """Compute the section and write ``--json``; usage problems raise :class:`CLIError` (exit 2)."""
    through = parse_through(args.through)
    check_output_file(args.json, "--json")
    result = sections.section_report(args.settings, args.nc, through=through, slack=args.slack, tol=args.tol)
    path = report.write_json(args.json, result)
    print(f"section {args.settings} n_c={args.nc} through={through or 'origin'} slack={args.slack}: "
          f"{len(result['vertices'])} vertices, area {result['area']:.4g}, {result['n_lps']} LPs, "
          f"covers the expected set: {result['covers']}; wrote {path}")
    return 0
