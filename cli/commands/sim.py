"""`fcp sim`: the closed loop in one process, in simulated time (faster than real time)."""

from __future__ import annotations

import argparse
import sys

from bench.baselines import PLANNERS, SAMPLING, make_planner
from cli.commands import UsageError, fmt_num, scenario_arg
from common import strict_json
from common.metrics import CommonRoadVerdict
from common.plotting import plot_run
from common.scenario import Scenario
from runtime.closed_loop import ClosedLoopConfig, PathOutage, SimOutcome, run_closed_loop


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="closed loop in one process, simulated time")
    p.add_argument("--scenario", required=True, help="scenario JSON file, or a CommonRoad XML file")
    p.add_argument("--solution", metavar="XML", help="CommonRoad scenario: write the driven trajectory as a "
                   "CommonRoad solution (KS model) and add CommonRoad's verdict to the report")
    p.add_argument("--report", required=True, metavar="JSON", help="write the run report here")
    p.add_argument("--planner", default="fcp", choices=tuple(PLANNERS),
                   help="local path planner (everything else stays the same)")
    p.add_argument("--policy", help="decision policy (cost, risk, hysteresis)")
    p.add_argument("--seed", type=int, help="perception-noise seed (default: the scenario's)")
    p.add_argument("--planner-seed", type=int,
                   help=f"seed of a sampling planner ({', '.join(sorted(SAMPLING))}; default: --seed, else 0)")
    p.add_argument("--plot", metavar="PNG", help="write the run as a figure (like the paper's Fig. 5)")
    p.add_argument("--path-outage", metavar="START:DURATION", type=path_outage,
                   help="no path reaches the tracker from START for DURATION [s], the optimizer restarted after "
                        "(a crashed Path Optimizer; `fcp bench outage` sweeps START)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=run)


def path_outage(text: str) -> PathOutage:
    """`START:DURATION` [s] → PathOutage (argparse reports the error in one line)."""
    try:
        start, duration = (float(v) for v in text.split(":"))
        return PathOutage(start=start, duration=duration)
    except ValueError:  # pydantic's ValidationError is a ValueError
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected START:DURATION in seconds, START ≥ 0 and DURATION > 0 (e.g. 3.5:2.2)") from None


def solution_verdict(scenario: Scenario, outcome: SimOutcome, path: str) -> CommonRoadVerdict:
    """Write the run as a CommonRoad solution and score it with CommonRoad's checker."""
    from common import commonroad

    commonroad.write_solution(scenario, outcome.states, path)
    assert scenario.source is not None  # checked before the run
    return CommonRoadVerdict(solution=path, **commonroad.check_solution(scenario.source.file, path))


def run(args: argparse.Namespace) -> int:
    scenario = scenario_arg(args.scenario)
    try:
        seed = args.planner_seed if args.planner_seed is not None else (args.seed if args.seed is not None else 0)
        planner = make_planner(args.planner, scenario, seed=seed, policy=args.policy)
    except ValueError as err:
        raise UsageError(str(err)) from None

    def progress(t: float) -> None:
        if not args.quiet and sys.stderr.isatty():
            print(f"\rsim {scenario.name}: t = {t:5.1f} / {scenario.time_limit:.0f} s", end="", file=sys.stderr)

    if args.solution and scenario.source is None:
        raise UsageError(f"--solution: {args.scenario} is not a CommonRoad scenario")
    outcome = run_closed_loop(scenario, planner, seed=args.seed, progress=progress,
                              config=ClosedLoopConfig(path_outage=args.path_outage))
    if not args.quiet and sys.stderr.isatty():
        print(file=sys.stderr)
    if args.solution:
        outcome.report = outcome.report.model_copy(update={"commonroad": solution_verdict(scenario, outcome, args.solution)})
    strict_json.write(args.report, outcome.report.model_dump())
    if args.plot:
        r = outcome.report
        plot_run(outcome.frames, outcome.trajectory, scenario, planner.ref,
                 f"{scenario.name} — {r.planner}: {'passed' if r.passed else 'FAILED'}", args.plot)
    r = outcome.report
    st = r.planner_stats
    print(f"{scenario.name} [{r.planner}]: {'passed' if r.passed else 'FAILED'} collision={r.collision} "
          f"left_road={r.left_road} reached_goal={r.reached_goal} completion={fmt_num(r.completion_time, '.2f')} s "
          f"cycles={st.cycles} fallbacks={st.fallbacks} plan p50={fmt_num(st.plan_ms_p50, '.2f')} "
          f"p99={fmt_num(st.plan_ms_p99, '.2f')} max={fmt_num(st.plan_ms_max, '.2f')} ms")
    if r.first_collision is not None:
        print(f"  {r.first_collision.describe()}")
    if r.commonroad is not None:
        v = r.commonroad
        print(f"CommonRoad {args.solution}: valid_solution={v.valid} goal_reached={v.goal_reached} "
              f"collision={v.collision} off_road={v.off_road} feasible={v.feasible} "
              f"cost({v.cost_function})={fmt_num(v.cost, '.3f')}" + (f" — {v.message}" if v.message else ""))
    return 0 if r.passed else 1
