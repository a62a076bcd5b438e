"""``cache rebuild [--missing-only] [--scheduler ADDRESS] [--workers N]``: recompute every cached
result of the notebooks (``make cache``), on this machine or on a Dask cluster."""

from __future__ import annotations

import json
import sys

from cmdlib import lazy
from cmdlib.cli.common import EXIT_OK, add_executor_arguments, executor_from_args

__all__ = ["CACHE_REBUILDERS", "add_parser", "run"]

#: (name, module) of every cache rebuild, in the order they run; each module's ``rebuild_cache``
#: takes ``executor``, ``progress`` and ``refresh`` and returns a JSON-able summary.
CACHE_REBUILDERS = (("sections", lazy.module("cmdlib.analysis.sections")),
                    ("monte carlo", lazy.module("cmdlib.analysis.montecarlo")),
                    ("attribution", lazy.module("cmdlib.analysis.attribution")))


def add_parser(subparsers) -> None:
    """Register the ``cache`` subcommand."""
    p = subparsers.add_parser("cache", description="Recompute the cached sweeps and studies of the notebooks.")
    p.add_argument("action", choices=("rebuild",), help="rebuild: recompute and overwrite every cached result")
    p.add_argument("--missing-only", action="store_true", help="only compute results that are not cached yet")
    add_executor_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run every rebuild of :data:`CACHE_REBUILDERS` on one executor; print one summary line each."""
    with executor_from_args(args) as executor:
        for name, module in CACHE_REBUILDERS:
            summary = module.rebuild_cache(executor=executor, progress=sys.stderr.isatty(),
                                           refresh=not args.missing_only)
            print(f"{name}: {json.dumps(summary, default=str)}")
    return EXIT_OK
