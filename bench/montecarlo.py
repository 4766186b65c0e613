"""`fcp bench montecarlo`: the paper's Table II — Monte Carlo trials of FCP against A*.

Trial i randomizes the scenario by its `randomize` block with `np.random.default_rng([seed, i])`
(`Scenario.randomized`), perceives it with noise seed `seed + i` and gives a sampling planner
seed i; every planner drives the same trials, everything but the local path planner identical.
Per planner: mean and sample standard deviation (ddof = 1) over the trials of completion time
(over the trials that reached the goal), acc min/max, jerk min/max, angular acc max and angular
jerk max, plus how many trials collided, passed and completed. Trials run in parallel on all
cores, with a progress bar on stderr.

Trial i of a planner is `fcp bench montecarlo --trials 1 --first i …` (the same randomization).

`--policies cost,risk,hysteresis` drives FCP once per decision policy (rows `fcp/cost`, …) on
the same trials. Every row also counts the trials that stopped short (no goal, no collision, no
leaving the road by the time limit: a safe stop before a blocked road) and the share of trials
whose every obstacle changed sides at most once (`RunReport.side_switches`), and the planning cycle's wall time over
every cycle of its trials: p50, p99, max and the ratios max/p50, p99/p50 (`bench.runs.cycle_times`), and its CPU
time the same way (`cycle_cpu`: the cost of a cycle without a busy machine's scheduling waits).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any

import numpy as np

from bench.compare import parse_planners
from bench.runs import Job, RunResult, add_run_flags, cycle_times, machine, markdown_table, run_jobs
from common import strict_json
from common.metrics import drive_differences
from common.model import POLICY_NAMES
from common.scenario import Scenario, ScenarioError, load_scenario
from common.usage import UsageError

METRICS = ("completion_time", "acc_min", "acc_max", "jerk_min", "jerk_max", "ang_acc_max", "ang_jerk_max")
LABELS = ("Time [s]", "Acc. min [m/s²]", "Acc. max [m/s²]", "Jerk min [m/s³]", "Jerk max [m/s³]",
          "Ang. acc. max [rad/s²]", "Ang. jerk max [rad/s³]")


def trial_scenario(scenario: Scenario, i: int) -> Scenario:
    """Trial i's randomized scenario (the same for every planner)."""
    return scenario.randomized(np.random.default_rng([scenario.seed, i]))


def jobs_for(scenario: Scenario, planners: list[str], trials: int, first: int = 0,
             policies: list[str] | None = None) -> list[Job]:
    """Trial jobs per planner; with `policies`, FCP once per policy (the baselines have none)."""
    out = []
    for i in range(first, first + trials):
        sc = trial_scenario(scenario, i)
        for name in planners:
            options: list[str | None] = [*policies] if policies and name == "fcp" else [None]
            for policy in options:
                out.append(Job(scenario=sc, planner=name, world_seed=scenario.seed + i, planner_seed=i, tag=i,
                               policy=policy))
    return out


def _value(r: RunResult, key: str) -> float | None:
    return r.report.completion_time if key == "completion_time" else getattr(r.report.metrics, key)


def summarize(results: list[RunResult]) -> dict[str, Any]:
    mean, std = {}, {}
    for key in METRICS:
        v = np.array([x for x in (_value(r, key) for r in results) if x is not None], dtype=float)
        mean[key] = float(v.mean()) if v.size else None
        std[key] = float(v.std(ddof=1)) if v.size > 1 else (0.0 if v.size else None)
    reports = [r.report for r in results]
    stopped = [not (rep.reached_goal or rep.collision or rep.left_road) for rep in reports]
    steady = [all(n <= 1 for n in rep.side_switches.values()) for rep in reports]
    return {
        "collisions": int(sum(rep.collision for rep in reports)),
        "passed": int(sum(rep.passed for rep in reports)),
        "completed": int(sum(rep.reached_goal for rep in reports)),
        "left_road": int(sum(rep.left_road for rep in reports)),
        "stopped_short": int(sum(stopped)),
        "goal_or_stop": int(sum(rep.passed or stop for rep, stop in zip(reports, stopped))),
        "max_side_switches": max((max(rep.side_switches.values(), default=0) for rep in reports), default=0),
        "steady_share": float(np.mean(steady)) if steady else 0.0,
        "mean": mean, "std": std,
        "failed_trials": [r.job.tag for r in results if not r.report.passed],
        "runtime_s": float(np.mean([r.runtime_mean_s for r in results])),
        "cycle": cycle_times(results),  # over every planning cycle of every trial, wall time
        "cycle_cpu": cycle_times(results, cpu=True),  # and CPU time
    }


def montecarlo(scenario: Scenario, planners: list[str], trials: int, first: int = 0, processes: int | None = None,
               progress: bool = True, policies: list[str] | None = None, distributed: bool = False) -> dict[str, Any]:
    """The table of every planner (and FCP policy) over the trials. `distributed`: FCP's trials over the
    services under the sim clock, each report compared with the same trial in process (`distributed`: how
    many are identical in every computed field, and where one is not)."""
    jobs = jobs_for(scenario, planners, trials, first, policies)
    if distributed:
        if set(planners) != {"fcp"}:
            raise UsageError("--distributed: only FCP runs over the services (--planners fcp)")
        jobs = [dataclasses.replace(j, distributed=True) for j in jobs]
    results = run_jobs(jobs, processes, label=f"montecarlo {scenario.name}", progress=progress)
    labels = list(dict.fromkeys(job.label for job in jobs))
    table = {label: summarize([r for r in results if r.job.label == label]) for label in labels}
    out = {"scenario": scenario.name, "trials": trials, "first_trial": first, "planners": table,
           "machine": machine()}
    if distributed:
        local = run_jobs([dataclasses.replace(j, distributed=False) for j in jobs], processes,
                         label="the same trials in process", progress=progress)
        differences = {f"{a.job.label}#{a.job.tag}": d for a, b in zip(results, local, strict=True)
                       if (d := drive_differences(b.report.model_dump(), a.report.model_dump()))}
        out["distributed"] = {"runs": len(results), "identical": len(results) - len(differences),
                              "differences": differences}
    return out


def to_markdown(out: dict[str, Any]) -> str:
    names = list(out["planners"])

    def rows(kind: str) -> list[list[object]]:
        return [[n] + [("—" if out["planners"][n][kind][k] is None else out["planners"][n][kind][k]) for k in METRICS]
                for n in names]

    header = ["Model"] + list(LABELS)
    counts = markdown_table(["Model", "Trials", "Collisions", "Passed", "Reached goal", "Left road", "Stopped short",
                             "Goal or safe stop", "Side switches ≤ 1", "Max side switches", "Cycle p50 [ms]",
                             "p99 [ms]", "max [ms]", "max/p50", "p99/p50", "CPU p50 / p99 / max [ms]"],
                            [[n, out["trials"], p["collisions"], p["passed"], p["completed"], p["left_road"],
                              p["stopped_short"], p["goal_or_stop"], f"{100 * p['steady_share']:.0f} %",
                              p["max_side_switches"], p["cycle"]["p50_ms"], p["cycle"]["p99_ms"], p["cycle"]["max_ms"],
                              p["cycle"]["max_over_p50"], p["cycle"]["p99_over_p50"],
                              " / ".join(f"{p['cycle_cpu'][k]:.1f}" for k in ("p50_ms", "p99_ms", "max_ms"))]
                             for n, p in out["planners"].items()])
    m = out["machine"]
    return (f"Table II — `{out['scenario']}`, {out['trials']} randomized trials "
            f"({m['date']}, {m['cpu']}, {m['cores']} cores, load {m['load_avg']})\n\n"
            f"**Average**\n\n{markdown_table(header, rows('mean'))}\n\n"
            f"**Standard deviation**\n\n{markdown_table(header, rows('std'))}\n\n{counts}")


def parse_policies(text: str) -> list[str]:
    names = list(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    unknown = [n for n in names if n not in POLICY_NAMES]
    if unknown or not names:
        raise UsageError(f"unknown policy(ies) {unknown or text!r}; known: {', '.join(POLICY_NAMES)}")
    return names


def register_bench(verbs: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = verbs.add_parser("montecarlo", help="Table II: randomized trials of FCP against A*")
    p.add_argument("--scenario", required=True, help="scenario JSON file (with a randomize block)")
    p.add_argument("--trials", type=int, default=50, help="randomized trials [%(default)s]")
    p.add_argument("--first", type=int, default=0, help="index of the first trial [%(default)s]")
    p.add_argument("--planners", default="fcp,astar", help="comma-separated planners [%(default)s]")
    p.add_argument("--policies", help="comma-separated FCP decision policies, one row each "
                   f"({', '.join(POLICY_NAMES)}; default: the config's)")
    p.add_argument("--distributed", action="store_true",
                   help="drive FCP's trials over the services (fcp run --clock sim, a process per stage) and compare "
                   "each report with the same trial in process")
    add_run_flags(p)
    p.set_defaults(run=run, fail=p.error)


def run(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        planners = parse_planners(args.planners)
        policies = parse_policies(args.policies) if args.policies else None
        if args.trials < 1:
            raise UsageError(f"--trials must be at least 1, got {args.trials}")
        if scenario.randomize is None:
            raise UsageError(f"{args.scenario}: no 'randomize' block, every trial would be the same")
    except (ScenarioError, UsageError) as err:
        args.fail(str(err))
    out = montecarlo(scenario, planners, args.trials, args.first, args.jobs, progress=not args.quiet,
                     policies=policies, distributed=args.distributed)
    if args.json:
        print(strict_json.dumps(out, indent=2))
    if args.markdown or not args.json:
        print(to_markdown(out))
    if "distributed" in out:
        d = out["distributed"]
        print(f"over the services (sim clock): {d['identical']}/{d['runs']} trials identical to in process"
              + "".join(f"\n  {k}: {'; '.join(v[:3])}" for k, v in d["differences"].items()), file=sys.stderr)
        return 0 if not d["differences"] else 1
    return 0
