"""`fcp sim`: the closed loop in one process, in simulated time (faster than real time)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cli.commands import CliError, scenario_arg
from common.plotting import plot_run
from services.closed_loop import run_closed_loop
from services.pipeline import Planner

PLANNERS = ("fcp",)


def make_planner(name: str, scenario, policy: str | None = None):
    if name == "fcp":
        return Planner.for_scenario(scenario, policy=policy)
    raise CliError(f"unknown planner {name!r}; known: {', '.join(PLANNERS)}")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="closed loop in one process, simulated time")
    p.add_argument("--scenario", required=True, help="scenario JSON file")
    p.add_argument("--report", required=True, metavar="JSON", help="write the run report here")
    p.add_argument("--planner", default="fcp", help="local path planner: " + ", ".join(PLANNERS))
    p.add_argument("--policy", help="decision policy (cost, risk, hysteresis)")
    p.add_argument("--seed", type=int, help="perception-noise seed (default: the scenario's)")
    p.add_argument("--plot", metavar="PNG", help="write the run as a figure (like the paper's Fig. 5)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    scenario = scenario_arg(args.scenario)
    try:
        planner = make_planner(args.planner, scenario, args.policy)
    except ValueError as err:
        raise CliError(str(err)) from None

    def progress(t: float) -> None:
        if not args.quiet and sys.stderr.isatty():
            print(f"\rsim {scenario.name}: t = {t:5.1f} / {scenario.time_limit:.0f} s", end="", file=sys.stderr)

    outcome = run_closed_loop(scenario, planner, seed=args.seed, progress=progress)
    if not args.quiet and sys.stderr.isatty():
        print(file=sys.stderr)
    Path(args.report).write_text(json.dumps(outcome.report.model_dump(), indent=2))
    if args.plot:
        r = outcome.report
        plot_run(outcome.frames, outcome.trajectory, scenario, planner.ref,
                 f"{scenario.name} — {r.planner}: {'passed' if r.passed else 'FAILED'}", args.plot)
    r = outcome.report
    print(f"{scenario.name} [{r.planner}]: {'passed' if r.passed else 'FAILED'} collision={r.collision} "
          f"left_road={r.left_road} reached_goal={r.reached_goal} completion={r.completion_time} s "
          f"cycles={r.planner_stats.cycles} plan p50={r.planner_stats.plan_ms_p50:.2f} ms")
    return 0 if r.passed else 1
