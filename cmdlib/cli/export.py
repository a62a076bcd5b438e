"""``export --nc N --out DIR``: write one controller design as a self-contained C99 directory.

``python -m cmdlib export --nc 10 --out DIR && make -C DIR`` builds the controller
(:func:`cmdlib.export.export_controller`): ``DIR`` holds the design's data, the allocation-free
step, the DAQP sources of the installed version, a Makefile, a replay driver and a README.  By
default the campaign's stored working sets of the horizon are exported with the paper's settings
on Table I (``--no-start-table`` leaves them out).  ``--report FILE`` instead writes the
deployment report (:func:`cmdlib.export.deployment_report`: the C step against the Python step on
the paper's scenarios and ``--runs`` campaign draws, double and single precision, and the
footprint of the builds; the committed one is ``data/export/report.json``).

Bad input (one line on stderr, exit 2, nothing written): an existing non-empty ``--out``, unknown
settings or params, a design whose MAS did not converge, no C compiler, no DAQP sources.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from cmdlib import lazy
from cmdlib.cli.common import (EXPORT_PARAMS, EXPORT_PRECISIONS, EXPORT_SETTINGS, EXIT_OK, MAX_N_C, MAX_RUNS, CLIError,
                               bounded_int, check_output_dir, check_output_file)

export = lazy.module("cmdlib.export")
start_tables = lazy.module("cmdlib.analysis.start_tables")
report = lazy.module("cmdlib.report")

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> None:
    """Register ``export`` and its options."""
    p = subparsers.add_parser("export", description="Write one design as a C99 directory: data, allocation-free "
                              "step, DAQP's C sources, Makefile, replay driver.  Build it with make -C DIR.")
    p.add_argument("--nc", type=bounded_int(1, MAX_N_C), default=None, metavar="N", help="control horizon n_c = n_r")
    p.add_argument("--settings", default="paper", choices=EXPORT_SETTINGS,
                   help="controller settings (default: paper, as the campaign uses them)")
    p.add_argument("--params", default="table1", choices=EXPORT_PARAMS, help="robot parameters (default table1)")
    p.add_argument("--precision", default="double", choices=EXPORT_PRECISIONS, help="c_float of the C code (default double)")
    p.add_argument("--no-start-table", action="store_true",
                   help="do not export the campaign's stored working sets for the first QP of a run")
    p.add_argument("--daqp-src", type=Path, default=None, metavar="DIR",
                   help="DAQP's unpacked source distribution of the installed version (default: fetched once "
                        "into the cache with pip download)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="output directory (created; must be empty)")
    p.add_argument("--report", type=Path, default=None, metavar="FILE",
                   help="instead: write the deployment report (equality with Python, footprint) as JSON")
    p.add_argument("--runs", type=bounded_int(1, MAX_RUNS), default=200, help="campaign draws of --report (default 200)")
    p.set_defaults(func=run)


def _check_compiler() -> None:
    cc = os.environ.get("CC") or "cc"
    if shutil.which(cc) is None:
        raise CLIError(f"no C compiler found ({cc!r}): install gcc (Debian: apt-get install build-essential)")


def run(args) -> int:
    """Write the directory (or the report) and print one line; returns 0."""
    if args.report is not None:
        check_output_file(args.report, "--report")
        _check_compiler()
        report.write_json(args.report, export.deployment_report(args.runs))
        print(f"wrote {args.report}")
        return EXIT_OK
    if args.nc is None or args.out is None:
        raise CLIError("--nc and --out are required (or --report FILE)")
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise CLIError(f"--out {out}: exists and is not an empty directory")
    check_output_dir(out, "--out")
    _check_compiler()
    recipe = {"settings": args.settings, "n_c": args.nc, "params": args.params}
    design = export.named_design(**recipe)
    # the campaign's stored working sets belong to the paper's settings on Table I only
    table = (start_tables.campaign_start_table(args.nc) if not args.no_start_table and args.settings == "paper"
             and args.params == "table1" else None)
    export.export_controller(design, out, precision=args.precision, start_table=table, daqp_src=args.daqp_src,
                      recipe=recipe)
    what = "no stored working sets" if table is None else f"stored working sets of {table.n_points} points"
    print(f"wrote {out}: {args.settings} settings, n_c = {args.nc}, {args.params}, {args.precision} precision, "
          f"{what}; build with: make -C {out}")
    return EXIT_OK
