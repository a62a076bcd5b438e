"""``certify``: worst-case DAQP iterations and step time over the QP's feasible set.

``python -m cmdlib certify --nc N --samples M [--seed S] [--json FILE] [--plot FILE]`` runs
:func:`cmdlib.analysis.certify.certify` (hit-and-run samples of the feasible set, cold and
warm steps of the real controller, an adversarial search, the measured per-iteration cost)
and prints one table row: samples, worst cold and warm iterations (sampled and after the
adversarial search), epsilon of the scenario bound at ``--beta`` (default 1e-6), the
per-iteration cost and the bounds in ms.  ``--json FILE`` writes the whole report atomically
(keys ``n_c``, ``settings``, ``sampling``, ``cold``, ``warm``, ``scenario``, ``adversarial``,
``timing``, ``calibration``, ``bound``, ``worst_points``, ``worst_z``, ``machine``,
``wall_time_s``, ``created``; the committed ones are ``data/certify/nc<N>.json``), ``--plot
FILE`` the figure of :func:`cmdlib.plots.certify.plot_worst_cases`.  Output paths are checked
before any work.  The same ``--seed`` gives the same samples and iteration counts.
"""

from __future__ import annotations

import sys

from cmdlib import lazy
from cmdlib.cli.common import (EXIT_OK, MAX_N_C, CLIError, bounded_int, check_output_file, finite_float, output_path,
                               positive_float, positive_int)

__all__ = ["add_parser", "run", "PROGRESS_MIN_SAMPLES"]

analysis_certify = lazy.module("cmdlib.analysis.certify")
plots_certify = lazy.module("cmdlib.plots.certify")
report = lazy.module("cmdlib.report")

#: Runs with at least this many samples show a progress bar on stderr.
PROGRESS_MIN_SAMPLES = 2000
#: ``cmdlib.analysis.certify.DEFAULT_BETA`` (see :mod:`cmdlib.cli.common`).
DEFAULT_BETA = 1e-6

_FORMATS = {"epsilon": ".3g", "epsilon (ESS)": ".3g", "beta": ".0e", "ms/iteration": ".4f", "cold bound ms": ".3f",
            "warm bound ms": ".3f"}


def add_parser(subparsers) -> None:
    """Register ``certify`` on the subcommand parsers of :func:`cmdlib.cli.build_parser`."""
    p = subparsers.add_parser("certify", description="Certify the worst-case DAQP iterations and step time of the "
                              "controller over the states and previews where its QP is feasible; see "
                              "cmdlib.analysis.certify.")
    p.add_argument("--nc", type=bounded_int(1, MAX_N_C), required=True, metavar="N",
                   help="horizon n_c = n_r of the certified controller")
    p.add_argument("--samples", type=positive_int, required=True, metavar="M",
                   help="hit-and-run samples (>= 100000 for the committed results)")
    p.add_argument("--seed", type=bounded_int(0), default=0, metavar="S", help="seed, >= 0 (default 0)")
    p.add_argument("--beta", type=finite_float, default=DEFAULT_BETA, metavar="B",
                   help=f"confidence parameter of the scenario bound (default {DEFAULT_BETA:g})")
    p.add_argument("--thin", type=positive_int, default=100, metavar="K",
                   help="hit-and-run steps between two samples of a chain (default 100)")
    p.add_argument("--chains", type=positive_int, default=64, metavar="C", help="chains (default 64)")
    p.add_argument("--box-scale", type=positive_float, default=1.0, metavar="F",
                   help="factor on the velocity and angle half-widths of the box (default 1)")
    p.add_argument("--search-starts", type=positive_int, default=10, metavar="K",
                   help="worst samples the adversarial search starts from (default 10)")
    p.add_argument("--search-steps", type=positive_int, default=100, metavar="K",
                   help="perturbations tried per start (default 100)")
    p.add_argument("--start-table", action="store_true",
                   help="start the cold step from the campaign's stored working sets (cmdlib.analysis.start_tables)")
    p.add_argument("--json", type=output_path, default=None, metavar="FILE", help="write the report to FILE")
    p.add_argument("--plot", type=output_path, default=None, metavar="FILE", help="save the worst-case figure to FILE")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


class _Progress:
    """tqdm bars on stderr, one per stage of :func:`certify`."""

    def __init__(self, enabled: bool) -> None:
        self.enabled, self.bars = enabled, {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        import tqdm

        bar = self.bars.get(stage)
        if bar is None:
            bar = self.bars[stage] = tqdm.tqdm(total=total, desc=stage, file=sys.stderr, leave=False)
        bar.update(done - bar.n)

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()


def run(args) -> int:
    """Runner of ``python -m cmdlib certify`` (module docstring); returns 0.  :class:`CLIError` for ``--beta``
    outside (0, 1) or an output path that cannot be written."""
    if not 0 < args.beta < 1:
        raise CLIError(f"--beta must be in (0, 1), got {args.beta:g}")
    check_output_file(args.json, "--json")
    check_output_file(args.plot, "--plot")
    progress = _Progress(not args.no_progress and args.samples >= PROGRESS_MIN_SAMPLES)
    try:
        result = analysis_certify.certify(
            args.nc, args.samples, seed=args.seed, beta=args.beta, box_scale=args.box_scale, chains=args.chains,
            thin=args.thin, adversarial_starts=args.search_starts, adversarial_steps=args.search_steps,
            start_table=args.start_table, progress=progress)
    finally:
        progress.close()
    result = report.round_floats(report.to_jsonable(result), 8)
    print(report.markdown_table(analysis_certify.summary_rows([result]), formats=_FORMATS))
    print(f"\n{result['scenario']['statement']}; wall time {result['wall_time_s']:.1f} s")
    if args.json is not None:
        print(f"wrote {report.write_json(args.json, result)}")
    if args.plot is not None:
        plots_certify.plot_worst_cases(result).figure.savefig(args.plot, dpi=120, bbox_inches="tight")
        print(f"wrote {args.plot}")
    return EXIT_OK
