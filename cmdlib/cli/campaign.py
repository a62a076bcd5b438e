"""``campaign --runs N [--seed S] [distribution options] [--scheduler ADDRESS | --workers N] --out DIR``.

The reliability campaign of :mod:`cmdlib.analysis.campaign`: writes ``DIR/campaign.json``,
``DIR/runs.npz`` and ``DIR/summary.json`` after every chunk of runs; the same command continues
an interrupted campaign, and ``--runs N --out DIR`` alone continues the campaign in ``DIR``
with its own settings and seed.  ``--only I`` re-runs run ``I`` alone (settings and seed from
``--from CAMPAIGN_DIR`` or from the options) and writes its run directory like ``simulate``,
with the run's record under ``"campaign"`` of its ``summary.json``.

Every campaign directory read (``--from``, or ``--out`` to continue) is verified first
(:mod:`cmdlib.analysis.campaign_store`): a damaged one is one error line naming the file (exit 2),
unless ``--recompute-damaged`` repairs it (:func:`~cmdlib.analysis.campaign.run_campaign`).
``--only I`` with ``--from`` must name a run of that campaign; without it, any run ``I`` below
``MAX_RUNS`` is valid: run ``I`` of ``(settings, seed)`` depends on nothing else.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cmdlib import lazy
from cmdlib.cli.common import (BACKENDS, CAMPAIGN_PLANTS, EXIT_FAILED_CHECK, EXIT_OK, INPUT_LIMIT_TOL, MAX_RUNS,
                               STATE_NAMES, CLIError, add_executor_arguments, bounded_int, check_output_dir,
                               executor_from_args, finite_float, positive_int)

campaign = lazy.module("cmdlib.analysis.campaign")
campaign_store = lazy.module("cmdlib.analysis.campaign_store")
report = lazy.module("cmdlib.report")

__all__ = ["add_parser", "run"]

#: Options of the distribution: option destination -> CampaignSettings field.
_DISTRIBUTION = {"initial": "initial", "step": "step_amplitude", "step_probability": "step_probability",
                 "step_window": "step_window", "duration": "duration", "nc": "n_c", "plant": "plant",
                 "backend": "backend"}

_EPILOG = f"""Falls are the study's result, not an error of the command: they are counted in summary.json
and listed with their run indices; reproduce one with
  python -m cmdlib campaign --from DIR --only I --out RUN_DIR

exit status:
  {EXIT_OK}  the campaign finished (whatever fell) and the hard torque limit held in every run
     before the safety clip
  {EXIT_FAILED_CHECK}  the controller's input exceeded the torque limit by more than {INPUT_LIMIT_TOL:g} N m before the
     clip in some run (files written), or a replayed run (--only with --from) differs from its record
  2  bad arguments or a damaged campaign directory (one line on stderr, nothing computed)
  130  interrupted: every finished chunk is kept, the same command continues
"""


def add_parser(subparsers) -> None:
    """Register ``campaign`` and its options."""
    p = subparsers.add_parser(
        "campaign",
        description="Randomised closed loops of the dual-mode MPC on the nonlinear plant (see\n"
                    "cmdlib.analysis.campaign for the distribution). Defaults: theta_p in [-0.3, 0.3] rad,\n"
                    "v_x in [-1, 1] m/s, v_y in [-2, 2] m/s, phi_dot in [-3, 3] rad/s, one step of each of\n"
                    "r_x, r_y, r_phi in [-1, 1] at a time in [0, 3] s, 8 s runs.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--runs", type=bounded_int(1, MAX_RUNS), default=None, metavar="N",
                   help=f"number of runs, at most {MAX_RUNS} (default 100, or the runs already in --out)")
    p.add_argument("--seed", type=bounded_int(0), default=None, metavar="S", help="campaign seed (default 0)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory (created)")
    p.add_argument("--only", type=bounded_int(0, MAX_RUNS - 1), default=None, metavar="I",
                   help="re-run run I alone and write its time series to --out (with --from: a run of it)")
    p.add_argument("--from", dest="source", type=Path, default=None, metavar="CAMPAIGN_DIR",
                   help="with --only: take settings and seed from this campaign and check the stored record")
    p.add_argument("--csv", action="store_true", help="with --only: also write timeseries.csv")
    p.add_argument("--recompute-damaged", action="store_true",
                   help="continue a --out that does not verify: recompute its damaged runs, rewrite its other files")
    d = p.add_argument_group("distribution (default: cmdlib.analysis.campaign.CampaignSettings)")
    d.add_argument("--initial", nargs=3, action="append", default=None, metavar=("STATE", "LO", "HI"),
                   help=f"uniform range of an initial state, repeatable; replaces the default ranges "
                        f"(states: {', '.join(STATE_NAMES)}; unlisted states start at 0)")
    d.add_argument("--step", nargs=2, type=finite_float, default=None, metavar=("LO", "HI"),
                   help="range of the step amplitudes of r_x, r_y (m) and r_phi (rad) (default -1 1)")
    d.add_argument("--step-probability", type=finite_float, default=None, metavar="P",
                   help="probability that an axis steps (default 1)")
    d.add_argument("--step-window", nargs=2, type=finite_float, default=None, metavar=("T0", "T1"),
                   help="range of the step times in s (default 0 3)")
    d.add_argument("--duration", type=finite_float, default=None, metavar="T", help="run length in s (default 8)")
    d.add_argument("--nc", type=positive_int, default=None, metavar="N", help="control horizon n_c = n_r (default 10)")
    d.add_argument("--plant", choices=CAMPAIGN_PLANTS, default=None, help="plant (default nonlinear)")
    d.add_argument("--backend", choices=BACKENDS, default=None, help="QP backend (default daqp)")
    add_executor_arguments(p)
    p.add_argument("--chunk", type=positive_int, default=100, metavar="N", help="runs between two writes (default 100)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _initial(triples) -> dict:
    out = {}
    for name, lo, hi in triples:
        try:
            out[name] = (float(lo), float(hi))
        except ValueError:
            raise CLIError(f"--initial {name} {lo} {hi}: LO and HI must be numbers") from None
    return out


def _settings(args) -> campaign.CampaignSettings | None:
    """The settings given by the options (None if no distribution option was given)."""
    given = {field: getattr(args, dest) for dest, field in _DISTRIBUTION.items() if getattr(args, dest) is not None}
    if not given:
        return None
    if "initial" in given:
        given["initial"] = _initial(given["initial"])
    return campaign.CampaignSettings(**given)


def _replay(args, settings) -> int:
    if campaign_store.holds_campaign(args.out):
        raise CLIError(f"--out {args.out} holds a campaign: write the run elsewhere, "
                       f"e.g. --out {args.out}/run-{args.only}")
    source = None
    if args.source is not None:
        if not campaign_store.holds_campaign(args.source):
            raise CLIError(f"--from {args.source}: no campaign there")
        if settings is not None or args.seed is not None:
            raise CLIError("--from takes the settings and the seed from the campaign: give neither")
        source = campaign.load_campaign(args.source)  # verified whole: a damaged directory is one error line
        if args.only >= len(source):
            raise CLIError(f"--only {args.only}: the campaign in {args.source} has {len(source)} runs "
                           f"(0 to {len(source) - 1})")
        settings, seed = source.settings, source.seed
    else:
        settings, seed = settings or campaign.CampaignSettings(), 0 if args.seed is None else args.seed
    result, record = campaign.replay(settings, seed, args.only, progress=not args.no_progress)
    matches = source.same_run(args.only, record) if source is not None else None
    summary = dict(result.summary())
    row = {k: v[0] for k, v in campaign.record_columns([record]).items()}
    summary["campaign"] = report.to_jsonable({"seed": seed, "index": args.only, "settings": settings, "record": row,
                                       "matches_stored_record": matches})
    written = result.save(args.out, csv=args.csv, summary=summary)
    h = result.health
    check = {None: "", True: "; matches its stored record", False: "; DIFFERS from its stored record"}[matches]
    print(f"run {args.only} (seed {seed}): {'fell at t = %g s' % h.fall_time if h.fell else 'stayed up'}, "
          f"largest torque excess before the clip {record.input_violation:.3g} N m ({record.n_clipped} steps "
          f"clipped), {h.n_qp_failures} failed QP solves, "
          f"final error {list(record.final_error)}{check}; wrote {' and '.join(str(p) for p in written.values())}")
    status = EXIT_OK
    if matches is False:
        print(f"cmdlib campaign: error: run {args.only} differs from its record in {args.source}", file=sys.stderr)
        status = EXIT_FAILED_CHECK
    if record.input_violation > INPUT_LIMIT_TOL:
        print(f"cmdlib campaign: error: the controller's input exceeded the torque limit by "
              f"{record.input_violation:.3g} N m before the safety clip", file=sys.stderr)
        status = EXIT_FAILED_CHECK
    return status


def run(args) -> int:
    """Run (or continue) the campaign, or replay one run; the exit status of the epilog."""
    out = Path(args.out)
    check_output_dir(out, "--out")
    settings = _settings(args)
    if args.only is not None:
        if args.runs is not None or args.recompute_damaged:
            raise CLIError(f"--only replays one run: {'--runs' if args.runs is not None else '--recompute-damaged'} "
                           f"does not apply")
        return _replay(args, settings)
    if args.source is not None or args.csv:
        raise CLIError("--from and --csv apply to --only")
    seed, n_stored = 0 if args.seed is None else args.seed, None
    if settings is None and args.seed is None and campaign_store.holds_campaign(out):  # continue DIR as it was
        settings, seed, n_stored = campaign.stored_settings(out)  # run_campaign verifies the directory
    runs = args.runs if args.runs is not None else n_stored if n_stored is not None else 100
    with executor_from_args(args) as executor:
        result = campaign.run_campaign(settings, runs, seed=seed, out=out, executor=executor, chunk=args.chunk,
                                       progress=not args.no_progress, recompute_damaged=args.recompute_damaged)
    summary = campaign.campaign_summary(result)
    print(report.markdown_table(campaign.summary_rows(summary)))
    recomputed = (f"; repaired the damaged directory (see the warning above), {result.n_recomputed} runs "
                  f"recomputed" if result.repairs else "")
    print(f"{len(result)} runs ({result.n_computed} computed{recomputed}) in {result.wall_time_s:.1f} s on "
          f"{result.executor}; wrote {out}")
    torque = summary["torque"]
    if not torque["held"]:
        print(f"cmdlib campaign: error: the controller's input exceeded the torque limit by "
              f"{torque['input_violation']:.3g} N m before the safety clip ({torque['n_clipped_runs']} runs)",
              file=sys.stderr)
        return EXIT_FAILED_CHECK
    return EXIT_OK
