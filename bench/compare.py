"""`fcp bench compare`: the paper's Table I — FCP against A*, RRT* and B-RRT* in one scenario.

Each planner drives the scenario in the in-process closed loop (`fcp sim`), everything but the
local path planner identical. Deterministic planners (FCP, A*) run once; the sampling planners
run `--runs` times with planner seeds 0..runs−1 (same perception-noise seed, the scenario's),
and their metrics are averaged over the runs, as the paper averages RRT* and B-RRT* over 1000.
A sampling planner "passed" only if every run passed; `pass_rate` says how many did.

Run r of a planner is `fcp sim --scenario F --planner P --planner-seed r`.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from bench.baselines import PLANNERS, SAMPLING
from bench.runs import Job, RunResult, add_run_flags, machine, markdown_table, run_jobs
from common import strict_json
from common.scenario import Scenario, ScenarioError, load_scenario
from common.usage import UsageError

METRICS = ("max_delta_yaw", "avg_delta_yaw", "avg_path_deviation", "min_obstacle_distance", "avg_obstacle_distance")
ROWS = (  # (label in Table I, key)
    ("Scenario passed", "passed"), ("Run-time per call [s]", "runtime_s"), ("Max delta yaw [rad]", "max_delta_yaw"),
    ("Avg delta yaw [rad]", "avg_delta_yaw"), ("Avg path dev. [m]", "avg_path_deviation"),
    ("Min dist obs [m]", "min_obstacle_distance"), ("Avg dist obs [m]", "avg_obstacle_distance"),
    ("Pass rate", "pass_rate"), ("Runs", "runs"), ("Collisions", "collisions"), ("Left road", "left_road"),
    ("Completion time [s]", "completion_time"), ("Fallback cycles", "fallbacks"),
)


def jobs_for(scenario: Scenario, planners: list[str], runs: int, keep_trajectory: bool = False) -> list[Job]:
    out = []
    for name in planners:
        for r in range(runs if name in SAMPLING else 1):
            out.append(Job(scenario=scenario, planner=name, world_seed=scenario.seed, planner_seed=r, tag=r,
                           keep_trajectory=keep_trajectory and r == 0))
    return out


def summarize(results: list[RunResult]) -> dict[str, Any]:
    """Table I entry of one planner from its runs (means over runs)."""
    reports = [r.report for r in results]
    mean = {k: float(np.mean([getattr(rep.metrics, k) for rep in reports])) for k in METRICS}
    done = [rep.completion_time for rep in reports if rep.completion_time is not None]
    return {
        "passed": all(rep.passed for rep in reports),
        "runtime_s": float(np.mean([r.runtime_mean_s for r in results])),
        **mean,
        "runs": len(reports),
        "pass_rate": float(np.mean([rep.passed for rep in reports])),
        "collisions": int(sum(rep.collision for rep in reports)),
        "left_road": int(sum(rep.left_road for rep in reports)),
        "reached_goal": int(sum(rep.reached_goal for rep in reports)),
        "completion_time": float(np.mean(done)) if done else None,
        "runtime_max_s": float(max(r.runtime_max_s for r in results)),
        "fallbacks": float(np.mean([rep.planner_stats.fallbacks for rep in reports])),
        "cycles": float(np.mean([rep.planner_stats.cycles for rep in reports])),
    }


def compare(scenario: Scenario, planners: list[str], runs: int, processes: int | None = None,
            progress: bool = True, keep_trajectory: bool = False) -> tuple[dict[str, Any], list[RunResult]]:
    jobs = jobs_for(scenario, planners, runs, keep_trajectory)
    results = run_jobs(jobs, processes, label=f"compare {scenario.name}", progress=progress)
    table = {name: summarize([r for r in results if r.job.planner == name]) for name in planners}
    return {"scenario": scenario.name, "runs": runs, "planners": table, "machine": machine()}, results


def to_markdown(out: dict[str, Any]) -> str:
    names = list(out["planners"])
    rows = [[label] + [_cell(out["planners"][n].get(key)) for n in names] for label, key in ROWS]
    m = out["machine"]
    head = (f"Table I — `{out['scenario']}`, sampling planners averaged over {out['runs']} seeds "
            f"({m['date']}, {m['cpu']}, {m['cores']} cores, load {m['load_avg']})")
    return head + "\n\n" + markdown_table(["Method/Metric"] + names, rows)


def _cell(v: object) -> object:
    return "—" if v is None else v


def plot_trajectories(results: list[RunResult], scenario: Scenario, out: str) -> None:
    """Executed trajectories of the first run of each planner over the scenario's obstacles at t = 0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.frenet import ReferencePath
    from simulation.world import World

    ref = ReferencePath(scenario.reference_path.waypoints)
    world = World(scenario)
    fig, ax = plt.subplots(figsize=(12, 3.2))
    s_line = np.linspace(0.0, ref.length, 400)
    for d, style in ((scenario.road.right_limit, "k-"), (scenario.road.left_limit, "k-"), (0.0, "g:")):
        ax.plot(*ref.to_cartesian(s_line, np.full_like(s_line, d)).T, style, lw=1)
    for ob in world.true_obstacles():
        ax.fill(*np.vstack([ob.footprint, ob.footprint[:1]]).T, color="tab:gray", alpha=0.8)
    for r in results:
        if len(r.trajectory):
            ax.plot(*r.trajectory.T, lw=1.5, label=f"{r.job.planner} ({'passed' if r.report.passed else 'failed'})")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(f"{scenario.name}: executed trajectories (oncoming car drawn at t = 0)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def parse_planners(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in PLANNERS]
    if unknown or not names:
        raise UsageError(f"unknown planner(s) {unknown or text!r}; known: {', '.join(PLANNERS)}")
    return names


def register_bench(verbs: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = verbs.add_parser("compare", help="Table I: FCP against A*, RRT*, B-RRT* in one scenario")
    p.add_argument("--scenario", required=True, help="scenario JSON file")
    p.add_argument("--planners", default=",".join(PLANNERS), help="comma-separated planners [%(default)s]")
    p.add_argument("--runs", type=int, default=10, help="seeds per sampling planner (the paper: 1000) [%(default)s]")
    add_run_flags(p)
    p.add_argument("--plot", metavar="PNG", help="write the executed trajectories (first run of each planner)")
    p.set_defaults(run=run, fail=p.error)


def run(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        planners = parse_planners(args.planners)
        if args.runs < 1:
            raise UsageError(f"--runs must be at least 1, got {args.runs}")
    except (ScenarioError, UsageError) as err:
        args.fail(str(err))  # one line on stderr, exit 2
    out, results = compare(scenario, planners, args.runs, args.jobs, progress=not args.quiet,
                           keep_trajectory=bool(args.plot))
    if args.plot:
        plot_trajectories(results, scenario, args.plot)
    if args.json:
        print(strict_json.dumps(out, indent=2))
    if args.markdown or not args.json:
        print(to_markdown(out))
    return 0

