"""`fcp bench outage`: the drive when the Path Optimizer dies for a while, at every moment of the drive.

Each scenario is driven once as it is (`fcp sim`), then once per outage start: from `--from` to `--to`
(default: that drive's completion) every `--every` seconds, no path reaches the tracker for `--duration` seconds and the
planner's optimizer is restarted after it without its warm start (`ClosedLoopConfig.path_outage`), as a
SIGKILLed optimizer process brought back by its supervisor or restart policy is. The stages upstream go on.
Per scenario: how many of those drives collided, stopped short of the goal (a car that stood and never went
on), left the road or passed; how many stood in the outage inside the band of a car that then passed it, and of
those how many had a rest outside every band within reach (`bench.rests`: the minimal-risk stop's way out at the
outage's start); the smallest obstacle distance over them; the median delay against the drive without an outage;
and each failed start with its first collision. `--plot` draws the smallest obstacle
distance of each drive against its outage start, failures marked.

One drive of the sweep is `fcp sim --scenario F --path-outage START:DURATION`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from bench.runs import Job, RunResult, add_run_flags, machine, markdown_table, run_jobs
from common import strict_json
from common.scenario import Scenario, ScenarioError, load_scenario
from common.usage import UsageError
from composition.closed_loop import PathOutage


def starts_for(completion: float, first: float, every: float, last: float | None = None) -> list[float]:
    """Outage starts from `first` every `every` up to `last` (inclusive; default: up to, not at, the undisturbed
    drive's completion) [s]."""
    end = completion if last is None else min(last + 1e-9, completion)
    return [round(float(t), 6) for t in np.arange(first, end, every)]


def summarize(reference: RunResult, results: list[RunResult]) -> dict[str, Any]:
    """One scenario's row: counts over the sweep's drives and the failed starts."""
    reports = [r.report for r in results]
    base = reference.report.completion_time
    delays = [rep.completion_time - base for rep in reports if rep.completion_time is not None and base is not None]
    stopped = [not (rep.reached_goal or rep.collision or rep.left_road) for rep in reports]
    failed = []
    for r in results:
        if r.report.passed:
            continue
        hit = r.report.first_collision
        failed.append({"start": r.job.outage.start if r.job.outage else None,
                       "collision": hit.model_dump() if hit else None,
                       "stopped_short": not (r.report.reached_goal or r.report.collision or r.report.left_road),
                       "left_road": r.report.left_road})
    rests = [r.band_rest for r in results if r.band_rest is not None]
    return {
        "drives": len(reports),
        "passed": int(sum(rep.passed for rep in reports)),
        "collisions": int(sum(rep.collision for rep in reports)),
        "stopped_short": int(sum(stopped)),
        "left_road": int(sum(rep.left_road for rep in reports)),
        # stood in a passing car's band in the outage; of those, with a rest outside every band within reach
        "band_rests": int(sum(b.in_band for b in rests)),
        "avoidable_band_rests": int(sum(b.avoidable for b in rests)),
        "way_out": {kind: int(sum(b.way_out == kind for b in rests)) for kind in sorted({str(b.way_out) for b in rests})},
        "min_obstacle_distance": float(min(rep.metrics.min_obstacle_distance for rep in reports)) if reports else None,
        "reference": {"passed": reference.report.passed, "completion_time": base,
                      "min_obstacle_distance": reference.report.metrics.min_obstacle_distance},
        "delay_p50": float(np.median(delays)) if delays else None,
        "delay_max": float(np.max(delays)) if delays else None,
        "failed": failed,
        "sweep": [{"start": r.job.outage.start if r.job.outage else None, "passed": r.report.passed,
                   "collision": r.report.collision, "min_obstacle_distance": r.report.metrics.min_obstacle_distance,
                   "completion_time": r.report.completion_time,
                   "band_rest": None if r.band_rest is None else {"in_band": r.band_rest.in_band, "car": r.band_rest.car,
                                                                   "way_out": r.band_rest.way_out}}
                  for r in results],
    }


def outage_sweep(scenarios: list[Scenario], duration: float, every: float, first: float, last: float | None = None,
                 processes: int | None = None, progress: bool = True, policy: str | None = None) -> dict[str, Any]:
    references = run_jobs([Job(scenario=sc, planner="fcp", world_seed=sc.seed, planner_seed=0, policy=policy)
                           for sc in scenarios], processes, label="outage: undisturbed drives", progress=progress)
    per_scenario = []
    for sc, ref in zip(scenarios, references):
        end = ref.report.completion_time if ref.report.completion_time is not None else sc.time_limit
        per_scenario.append([Job(scenario=sc, planner="fcp", world_seed=sc.seed, planner_seed=0, tag=k, policy=policy,
                                 outage=PathOutage(start=t, duration=duration))
                             for k, t in enumerate(starts_for(end, first, every, last))])
    results = run_jobs([j for js in per_scenario for j in js], processes, label="outage sweep", progress=progress)
    table, at = {}, 0  # results come in job order
    for sc, ref, js in zip(scenarios, references, per_scenario):
        table[sc.name] = summarize(ref, results[at : at + len(js)])
        at += len(js)
    return {"duration": duration, "every": every, "first": first, "last": last, "policy": policy, "scenarios": table,
            "machine": machine()}


def to_markdown(out: dict[str, Any]) -> str:
    rows = []
    for name, row in out["scenarios"].items():
        ref = row["reference"]
        rows.append([name, row["drives"], row["passed"], row["collisions"], row["stopped_short"], row["left_road"],
                     row["band_rests"], row["avoidable_band_rests"],
                     "—" if row["min_obstacle_distance"] is None else row["min_obstacle_distance"],
                     ref["min_obstacle_distance"], "—" if row["delay_p50"] is None else row["delay_p50"],
                     "—" if row["delay_max"] is None else row["delay_max"]])
    m = out["machine"]
    last = "the undisturbed drive's completion" if out["last"] is None else f"{out['last']:g} s"
    head = (f"Path outages of {out['duration']:g} s, one drive per start every {out['every']:g} s from "
            f"{out['first']:g} s to {last} ({m['date']}, {m['cpu']}, load {m['load_avg']})")
    table = markdown_table(["Scenario", "Drives", "Passed", "Collisions", "Stopped short", "Left road",
                            "Stood in a band", "… with a way out", "Min obstacle dist. [m]", "… undisturbed [m]",
                            "Delay p50 [s]", "Delay max [s]"], rows)
    fails = [f"- {name} at {f['start']:g} s: "
             + (f"collision at t={f['collision']['t']:.2f} s with {f['collision']['obstacle']}"
                if f["collision"] else "stopped short" if f["stopped_short"] else "left the road")
             for name, row in out["scenarios"].items() for f in row["failed"]]
    return "\n\n".join([head, table] + (["\n".join(fails)] if fails else []))


def plot(out: dict[str, Any], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5))
    failed = 0
    for name, row in out["scenarios"].items():
        t = np.array([d["start"] for d in row["sweep"]], dtype=float)
        dist = np.array([d["min_obstacle_distance"] for d in row["sweep"]], dtype=float)
        ok = np.array([d["passed"] for d in row["sweep"]], dtype=bool)
        ax.plot(t, dist, marker=".", label=name)
        ax.plot(t[~ok], dist[~ok], "x", color="red", markersize=9)
        failed += int((~ok).sum())
    ax.plot([], [], "x", color="red", label=f"failed: {failed} (collision, stopped short or off the road)")
    ax.set_xlabel("outage start [s]")
    ax.set_ylabel("smallest obstacle distance of the drive [m]")
    ax.set_title(f"No path for {out['duration']:g} s, the optimizer restarted after")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def register_bench(verbs: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = verbs.add_parser("outage", help="the drive with the Path Optimizer down for a while, at every moment")
    p.add_argument("--scenario", required=True, action="append", help="scenario JSON file (repeat for more)")
    p.add_argument("--duration", type=float, default=2.0, help="how long no path comes [s] [%(default)s]")
    p.add_argument("--every", type=float, default=0.5, help="between outage starts [s] [%(default)s]")
    p.add_argument("--from", dest="first", type=float, default=0.5, help="first outage start [s] [%(default)s]")
    p.add_argument("--to", dest="last", type=float, help="last outage start [s] (default: up to the completion)")
    p.add_argument("--policy", help="FCP's decision policy (default: the config's)")
    add_run_flags(p)
    p.add_argument("--plot", metavar="PNG", help="write the smallest obstacle distance against the outage start")
    p.set_defaults(run=run, fail=p.error)


def run(args: argparse.Namespace) -> int:
    try:
        scenarios = [load_scenario(f) for f in args.scenario]
        for name, value, low in (("--duration", args.duration, 0.0), ("--every", args.every, 0.0)):
            if not value > low:
                raise UsageError(f"{name} must be above {low:g} s, got {value:g}")
        if not args.first >= 0.0:
            raise UsageError(f"--from must be at least 0 s, got {args.first:g}")
        if args.last is not None and not args.last >= args.first:
            raise UsageError(f"--to must be at least --from ({args.first:g} s), got {args.last:g}")
        if args.plot and not Path(args.plot).parent.is_dir():
            raise UsageError(f"--plot: no folder {Path(args.plot).parent}")
    except (ScenarioError, UsageError) as err:
        args.fail(str(err))
    out = outage_sweep(scenarios, args.duration, args.every, args.first, args.last, args.jobs,
                       progress=not args.quiet, policy=args.policy)
    if args.plot:
        plot(out, args.plot)
    if args.json:
        print(strict_json.dumps(out, indent=2))
    if args.markdown or not args.json:
        print(to_markdown(out))
    return 0
