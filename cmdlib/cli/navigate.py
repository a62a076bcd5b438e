"""``navigate MAP --out DIR``: plan a known map and drive the plan with the heading-aware MPC (Section VI).

``MAP`` is a JSON map (:mod:`cmdlib.analysis.maps`; examples in ``data/maps/``), read and checked
before the planner, the controller or the closed loop is imported, so a bad map answers at once; the
run is :func:`cmdlib.analysis.navigation.navigate`, its directory that of
:meth:`~cmdlib.analysis.navigation.NavigationRun.save` (``plan.json`` and the files of ``simulate``).

``navigate --benchmark N [N ...] --out DIR`` times the planner on seeded random maps of ``N``
obstacles (:func:`cmdlib.analysis.planner.planning_benchmark`) and writes
``DIR/planning_benchmark.json`` with the machine it ran on.
"""

from __future__ import annotations

import argparse
import os
import sys
from datetime import datetime, timezone
from pathlib import Path

from cmdlib import lazy
from cmdlib.analysis.maps import MAX_OBSTACLES, MODES, load_map
from cmdlib.cli.common import (BACKENDS, EXIT_FAILED_CHECK, EXIT_FELL, EXIT_OK, INPUT_LIMIT_TOL, CLIError, bounded_int,
                               check_output_dir, output_path)

__all__ = ["add_parser", "run", "BENCHMARK_NAME"]

navigation = lazy.module("cmdlib.analysis.navigation")
planner = lazy.module("cmdlib.analysis.planner")
machine = lazy.module("cmdlib.analysis.machine")
report = lazy.module("cmdlib.report")

#: File written by ``navigate --benchmark``.
BENCHMARK_NAME = "planning_benchmark.json"

_EPILOG = f"""exit status:
  {EXIT_OK}  the robot reached the goal, its swept footprint kept a positive clearance and the controller's
     input kept the torque limit before the safety clip
  {EXIT_FAILED_CHECK}  the run finished but touched an obstacle, missed the goal or its controller's input exceeded the
     torque limit before the clip by more than {INPUT_LIMIT_TOL:g} N m (files written; summary.json "navigation"
     says which)
  2  bad arguments, a bad map (self-intersecting polygon, start or goal inside an obstacle, beyond the size
     limits of cmdlib.analysis.maps, ...) or no path (one line on stderr, nothing written)
  {EXIT_FELL}  the robot fell (files written)
"""


def add_parser(subparsers) -> None:
    """Register ``navigate`` and its options."""
    p = subparsers.add_parser(
        "navigate",
        description="Plan waypoints on a known map and run the heading-aware MPC through them on the nonlinear "
                    "plant; check the swept footprint against the obstacles.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("map", metavar="MAP", type=Path, nargs="?", help="map file (JSON polygons, see data/maps/)")
    p.add_argument("--mode", default="cmd", choices=tuple(MODES),
                   help="planner: cmd (sideways and forward moves, default) or twip (forward moves only)")
    p.add_argument("--backend", default="daqp", choices=BACKENDS, help="QP backend (default: daqp)")
    p.add_argument("--csv", action="store_true", help="also write DIR/timeseries.csv")
    p.add_argument("--benchmark", type=bounded_int(0, MAX_OBSTACLES), nargs="+", metavar="N",
                   help=f"instead of a map: time the planner on seeded random maps of N obstacles each and write "
                        f"DIR/{BENCHMARK_NAME}")
    p.add_argument("--seed", type=bounded_int(0), default=0, help="seed of the --benchmark maps (default: 0)")
    p.add_argument("--out", required=True, type=output_path, metavar="DIR", help="output directory (created)")
    p.set_defaults(func=run)


def _benchmark(args) -> int:
    """Time the planner on the random maps of ``--benchmark``, write the rows and the machine."""
    host = machine.machine_info()             # before the run: its load average is the load the run met
    rows = planner.planning_benchmark(args.benchmark, seed=args.seed, mode=args.mode)
    record = {"created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
              "command": "python -m cmdlib navigate --benchmark " + " ".join(map(str, args.benchmark))
                         + f" --seed {args.seed} --mode {args.mode} --out DIR",
              "seed": args.seed, "mode": args.mode, "rows": rows,
              "machine": {**host, "load_average_after": list(os.getloadavg())}}
    path = report.write_json(Path(args.out) / BENCHMARK_NAME, record)
    for r in rows:
        print(f"{r['obstacles']} obstacles: planned in {r['planning time (s)']:.2f} s "
              f"({r['nodes']} nodes, {r['graph poses']} poses, {r['graph edges']} edges)")
    print(f"wrote {path}")
    return EXIT_OK


def run(args) -> int:
    """Plan, run, write the run directory, print one line; the exit status of the epilog."""
    out = Path(args.out)
    check_output_dir(out, "--out")
    if (args.map is None) == (args.benchmark is None):
        raise CLIError("give a MAP or --benchmark N [N ...], not both" if args.map else
                       "give a MAP file (or --benchmark N [N ...])")
    if args.benchmark is not None:
        return _benchmark(args)
    nav = load_map(args.map)
    result = navigation.navigate(nav, mode=args.mode, backend=args.backend)
    written = result.save(out, csv=args.csv)
    s = result.summary()
    arrival = "not reached" if s["time_to_goal"] is None else f"{s['time_to_goal']:g} s"
    print(f"{nav.name} ({args.mode}): {s['n_waypoints']} waypoints, goal {arrival}, "
          f"min clearance {100 * s['min_clearance']:.2f} cm, max |tau| = {s['max_abs_input']:.6g} N m; "
          f"wrote {', '.join(str(p) for p in written.values())}")
    status = EXIT_OK
    problems = []
    if s["input_violation"] > INPUT_LIMIT_TOL:
        problems.append(f"the controller's input exceeded the torque limit by {s['input_violation']:.3g} N m before "
                        f"the safety clip ({s['n_clipped']} steps clipped)")
    if s["collision"]:
        problems.append("the swept footprint touches an obstacle")
    if s["time_to_goal"] is None:
        problems.append("the goal was not reached")
    if problems:
        print(f"cmdlib navigate: error: {'; '.join(problems)}", file=sys.stderr)
        status = EXIT_FAILED_CHECK
    if s["fell"]:
        print("cmdlib navigate: error: the robot fell", file=sys.stderr)
        status = EXIT_FELL
    return status
