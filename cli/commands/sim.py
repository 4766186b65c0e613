"""`fcp sim`: the closed loop in one process, in simulated time (faster than real time)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from bench.baselines import PLANNERS, SAMPLING, make_planner
from cli.commands import UsageError, add_prediction_flag, fmt_num
from common import strict_json
from common.metrics import CommonRoadVerdict, ProblemSetReport, RunReport
from common.plotting import plot_run
from common.scenario import Scenario
from common.usage import scenarios_arg
from composition.closed_loop import ClosedLoopConfig, PathOutage, SimOutcome, run_closed_loop
from simulation.drive import DriveConfig


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("sim", help="closed loop in one process, simulated time")
    p.add_argument("--scenario", required=True, help="scenario JSON file, or a CommonRoad XML file (each of its "
                   "planning problems driven)")
    p.add_argument("--planning-problem", type=int, metavar="ID",
                   help="CommonRoad scenario: drive this planning problem only (default: every one)")
    p.add_argument("--solution", metavar="XML", help="CommonRoad scenario: write the driven trajectories as a "
                   "CommonRoad solution (KS model), one per planning problem, and add CommonRoad's verdict to the "
                   "report")
    p.add_argument("--report", required=True, metavar="JSON", help="write the run report here")
    p.add_argument("--planner", default="fcp", choices=tuple(PLANNERS),
                   help="local path planner (everything else stays the same)")
    p.add_argument("--policy", help="decision policy (cost, risk, hysteresis)")
    add_prediction_flag(p)
    p.add_argument("--seed", type=int, help="perception-noise seed (default: the scenario's)")
    p.add_argument("--planner-seed", type=int,
                   help=f"seed of a sampling planner ({', '.join(sorted(SAMPLING))}; default: --seed, else 0)")
    p.add_argument("--plot", metavar="PNG", help="write the run as a figure (like the paper's Fig. 5; several "
                   "planning problems: one figure each, P.<id>.png)")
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


def solution_verdict(drives: Sequence[tuple[Scenario, SimOutcome]], path: str) -> CommonRoadVerdict:
    """Write the runs (one per planning problem) as one CommonRoad solution and score it with CommonRoad's checker."""
    from common import commonroad

    commonroad.write_solutions([(scenario, outcome.states) for scenario, outcome in drives], path)
    source = drives[0][0].source
    assert source is not None  # checked before the run
    return CommonRoadVerdict(solution=path, **commonroad.check_solution(source.file, path))


def run(args: argparse.Namespace) -> int:
    scenarios = scenarios_arg(args.scenario, args.planning_problem)
    if args.solution and scenarios[0].source is None:
        raise UsageError(f"--solution: {args.scenario} is not a CommonRoad scenario")
    config = ClosedLoopConfig(path_outage=args.path_outage, drive=DriveConfig(prediction=args.prediction))
    drives: list[tuple[Scenario, SimOutcome]] = []
    for scenario in scenarios:
        try:
            seed = args.planner_seed if args.planner_seed is not None else (args.seed if args.seed is not None else 0)
            planner = make_planner(args.planner, scenario, seed=seed, policy=args.policy)
        except ValueError as err:
            raise UsageError(str(err)) from None

        def progress(t: float, name: str = _name(scenario, len(scenarios)), limit: float = scenario.time_limit) -> None:
            if not args.quiet and sys.stderr.isatty():
                print(f"\rsim {name}: t = {t:5.1f} / {limit:.0f} s", end="", file=sys.stderr)

        outcome = run_closed_loop(scenario, planner, seed=args.seed, progress=progress, config=config)
        if not args.quiet and sys.stderr.isatty():
            print(file=sys.stderr)
        drives.append((scenario, outcome))
        if args.plot:
            r = outcome.report
            plot_run(outcome.frames, outcome.trajectory, scenario, planner.ref,
                     f"{_name(scenario, len(scenarios))} — {r.planner}: {'passed' if r.passed else 'FAILED'}",
                     _plot_path(args.plot, scenario, len(scenarios)))
        _print(_name(scenario, len(scenarios)), outcome.report)
    verdict = solution_verdict(drives, args.solution) if args.solution else None
    if len(drives) == 1:
        report: RunReport | ProblemSetReport = drives[0][1].report.model_copy(update={"commonroad": verdict})
        passed = drives[0][1].report.passed
    else:
        by_id = {str(s.source.planning_problem_id if s.source else i): o.report for i, (s, o) in enumerate(drives)}
        passed = all(r.passed for r in by_id.values())
        report = ProblemSetReport(scenario=drives[0][0].name, passed=passed, planning_problems=by_id,
                                  commonroad=verdict)
    strict_json.write(args.report, report.model_dump())
    if verdict is not None:
        print(f"CommonRoad {args.solution}: valid_solution={verdict.valid} goal_reached={verdict.goal_reached} "
              f"collision={verdict.collision} off_road={verdict.off_road} feasible={verdict.feasible} "
              f"cost({verdict.cost_function})={fmt_num(verdict.cost, '.3f')}"
              + (f" — {verdict.message}" if verdict.message else ""))
    return 0 if passed else 1


def _name(scenario: Scenario, problems: int) -> str:
    """The scenario's name, and its planning problem where the file has several."""
    if problems > 1 and scenario.source is not None:
        return f"{scenario.name} (planning problem {scenario.source.planning_problem_id})"
    return scenario.name


def _plot_path(plot: str, scenario: Scenario, problems: int) -> str:
    if problems == 1 or scenario.source is None:
        return plot
    p = Path(plot)
    return str(p.with_name(f"{p.stem}.{scenario.source.planning_problem_id}{p.suffix}"))


def _print(name: str, r: RunReport) -> None:
    st = r.planner_stats
    print(f"{name} [{r.planner}]: {'passed' if r.passed else 'FAILED'} collision={r.collision} "
          f"left_road={r.left_road} reached_goal={r.reached_goal} completion={fmt_num(r.completion_time, '.2f')} s "
          f"cycles={st.cycles} fallbacks={st.fallbacks} plan p50={fmt_num(st.plan_ms_p50, '.2f')} "
          f"p99={fmt_num(st.plan_ms_p99, '.2f')} max={fmt_num(st.plan_ms_max, '.2f')} ms")
    if r.first_collision is not None:
        print(f"  {r.first_collision.describe()}")
