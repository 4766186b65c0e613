"""`fcp convert`: a CommonRoad scenario and planning problem → an `fcp-scenario/2` JSON file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cli.commands import UsageError
from common.scenario import ScenarioError
from common.usage import convert_commonroad


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("convert", help="a CommonRoad XML scenario as an fcp scenario JSON file")
    p.add_argument("source", metavar="X.xml", help="CommonRoad scenario with its planning problem")
    p.add_argument("-o", "--output", required=True, metavar="X.json", help="write the fcp scenario here")
    p.add_argument("--planning-problem", type=int, metavar="ID",
                   help="the planning problem converted (default: the file's first)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if Path(args.source).suffix.lower() != ".xml":
        raise UsageError(f"{args.source}: not a CommonRoad file (.xml)")
    try:
        ((scenario, notes),) = convert_commonroad(args.source, args.planning_problem)
    except ScenarioError as err:
        raise UsageError(str(err)) from None
    for note in notes:
        print(f"fcp: warning: {args.source}: {note}", file=sys.stderr)
    Path(args.output).write_text(scenario.model_dump_json(indent=1, exclude_none=True) + "\n")
    road = scenario.road
    print(f"{args.output}: {scenario.name}, route {scenario.reference_path.length:.1f} m, road limits at "
          f"{len(road.profile.s) if road.profile else 0} stations, {len(scenario.obstacles)} obstacles, goal s "
          f"{scenario.goal.s:.1f}–{scenario.goal.s_max if scenario.goal.s_max is not None else float('inf'):.1f} m, "
          f"{len(notes)} warning(s)")
    return 0
