"""`fcp plan`: one planning cycle DP → DG → BG → PO at the scenario's start."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from cli.commands import UsageError, fmt_num, scenario_arg
from common import strict_json
from common.geometry import box_corners, convex_overlap
from common.model import CycleResult
from common.scenario import Scenario
from composition.pipeline import Planner
from simulation.world import World


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("plan", help="one planning cycle at the scenario's start")
    p.add_argument("--scenario", required=True, help="scenario JSON file")
    p.add_argument("--json", action="store_true", help="print the cycle as JSON")
    p.add_argument("--plot", metavar="PNG", help="write a figure of the cycle (like the paper's Fig. 4/5)")
    p.add_argument("--policy", help="decision policy (cost, risk, hysteresis)")
    p.add_argument("--noisy", action="store_true", help="perceive with the scenario's noise (seeded)")
    p.set_defaults(run=run)


def driven(cycle: CycleResult) -> np.ndarray:
    """The knots the car may be driven to: before the path's stop (a blocked corridor, where a FALLBACK leaves
    its corridor) when it has one, else all."""
    s = np.asarray(cycle.result.path.s)
    stop = cycle.result.stop_s
    return np.ones(len(s), dtype=bool) if stop is None else s < stop


def footprint_clear(cycle: CycleResult, scenario: Scenario, world: World) -> bool:
    """True when the ego footprint at every knot of the path the car may be driven to (`driven`) touches no true
    obstacle footprint."""
    veh = scenario.ego.vehicle
    path = cycle.result.path
    reach = driven(cycle)
    obstacles = [ob.footprint for ob in world.true_obstacles()]
    # bounding circles first: the separating-axis test runs only for pairs that may touch
    centres = [ob.mean(axis=0) for ob in obstacles]
    radii = [float(np.max(np.linalg.norm(ob - c, axis=1))) for ob, c in zip(obstacles, centres)]
    ego_r = 0.5 * float(np.hypot(veh.length, veh.width))
    for x, y, yaw in zip(path.x[reach], path.y[reach], path.yaw[reach]):
        ego = box_corners(x, y, yaw, veh.length, veh.width)
        if any(np.hypot(x - c[0], y - c[1]) <= r + ego_r and convex_overlap(ego, ob)
               for ob, c, r in zip(obstacles, centres, radii)):
            return False
    return True


def cycle_json(cycle: CycleResult, scenario: Scenario, world: World) -> dict[str, Any]:
    res, path, corridor, part = cycle.result, cycle.result.path, cycle.corridor, cycle.partition
    slack = max(res.max_slack, 0.0) + 1e-6 if np.isfinite(res.max_slack) else 1e-6
    reach = driven(cycle)[1:]
    inside = bool(np.all((path.d[1:] >= corridor.d_lb[1:] - slack)[reach])
                  and np.all((path.d[1:] <= corridor.d_ub[1:] + slack)[reach]))
    t = cycle.timings
    out: dict[str, Any] = strict_json.finite_or_none({
        "scenario": scenario.name,
        "status": res.status.value,
        "solver": res.solver,
        "cost": None if res.cost is None else float(res.cost),
        "iterations": res.iterations,
        "max_slack": res.max_slack,
        "message": res.message,
        "stop_s": None if res.stop_s is None else float(res.stop_s),
        "corridor": {"s": corridor.s.tolist(), "d_lb": corridor.d_lb.tolist(), "d_ub": corridor.d_ub.tolist(),
                     "blocked": corridor.blocked.tolist()},
        "path": {k: getattr(path, k).tolist() for k in ("s", "d", "x", "y", "yaw", "kappa")},
        "partition": {"lower": list(part.lower), "upper": list(part.upper), "risk": list(part.risk),
                      "blocked": list(part.blocked), "policy": part.policy},
        "timings_ms": {**t.by_stage(), "total": t.total},
        "checks": {
            "checked_before_s": None if res.stop_s is None else float(res.stop_s),
            "inside_corridor": inside,
            "footprint_clear": footprint_clear(cycle, scenario, world),
            "max_abs_kappa": float(np.max(np.abs(path.kappa), initial=0.0)),
            "kappa_limit": scenario.ego.vehicle.max_curvature,
        },
    })
    return out


def describe(out: dict[str, Any]) -> list[str]:
    """The text lines of `fcp plan` from its JSON: every status, a fallback's reason, a blocked stop."""
    t = out["timings_ms"]
    head = (f"{out['scenario']}: {out['status']} cost={fmt_num(out['cost'], '.3f')} iterations={out['iterations']} "
            + " ".join(f"{stage}={fmt_num(ms, '.2f')}" for stage, ms in t.items()) + " ms")
    lines = [head]
    if out["status"] == "fallback":
        lines.append(f"fallback: the solver failed, a safe path is flagged ({out['message'] or 'no reason given'})")
    elif out["status"] == "blocked":
        lines.append(f"blocked: the corridor closes at s = {fmt_num(out['stop_s'], '.2f')} m; stop before it"
                     + (f" ({out['message']})" if out["message"] else ""))
    p = out["partition"]
    lines.append(f"partition: lower={p['lower']} upper={p['upper']} risk={p['risk']} blocked={p['blocked']}")
    c = out["checks"]
    lines.append(f"inside corridor: {c['inside_corridor']}  footprint clear: {c['footprint_clear']}  "
                 f"max |κ| {fmt_num(c['max_abs_kappa'], '.4f')} ≤ {fmt_num(c['kappa_limit'], '.4f')}")
    return lines


def run(args: argparse.Namespace) -> int:
    scenario = scenario_arg(args.scenario)
    world = World(scenario)
    try:
        planner = Planner.for_scenario(scenario, policy=args.policy)
    except ValueError as err:
        raise UsageError(str(err)) from None
    rng = np.random.default_rng(scenario.seed)
    objects = world.perceive(rng) if args.noisy else world.perceive(rng, noise=False)
    cycle = planner.step(objects, world.ego_state())
    out = cycle_json(cycle, scenario, world)
    if args.plot:
        from common.plotting import plot_cycle

        plot_cycle(cycle, scenario, planner.ref, world, args.plot)
    if args.json:
        print(strict_json.dumps(out))
    else:
        print("\n".join(describe(out)))
        if args.plot:
            print(f"wrote {args.plot}")
    return 0
