"""`fcp plan`: one planning cycle DP → DG → BG → PO at the scenario's start."""

from __future__ import annotations

import argparse
import json

import numpy as np

from cli.commands import CliError, scenario_arg
from common.geometry import box_corners, convex_overlap
from common.model import CycleResult
from common.scenario import Scenario
from services.pipeline import Planner
from services.vehicle_bridge.sim import World


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="one planning cycle at the scenario's start")
    p.add_argument("--scenario", required=True, help="scenario JSON file")
    p.add_argument("--json", action="store_true", help="print the cycle as JSON")
    p.add_argument("--plot", metavar="PNG", help="write a figure of the cycle (like the paper's Fig. 4/5)")
    p.add_argument("--policy", help="decision policy (cost, risk, hysteresis)")
    p.add_argument("--noisy", action="store_true", help="perceive with the scenario's noise (seeded)")
    p.set_defaults(run=run)


def footprint_clear(cycle: CycleResult, scenario: Scenario, world: World) -> bool:
    """True when the ego footprint at every knot of the path touches no true obstacle footprint."""
    veh = scenario.ego.vehicle
    path = cycle.result.path
    obstacles = [ob.footprint for ob in world.true_obstacles()]
    for x, y, yaw in zip(path.x, path.y, path.yaw):
        ego = box_corners(x, y, yaw, veh.length, veh.width)
        if any(convex_overlap(ego, ob) for ob in obstacles):
            return False
    return True


def cycle_json(cycle: CycleResult, scenario: Scenario, world: World) -> dict:
    path, corridor, part = cycle.result.path, cycle.corridor, cycle.partition
    slack = max(cycle.result.max_slack, 0.0) + 1e-6
    inside = bool(np.all(path.d[1:] >= corridor.d_lb[1:] - slack) and np.all(path.d[1:] <= corridor.d_ub[1:] + slack))
    t = cycle.timings
    return {
        "scenario": scenario.name,
        "status": cycle.result.status.value,
        "solver": cycle.result.solver,
        "cost": cycle.result.cost if np.isfinite(cycle.result.cost) else None,
        "iterations": cycle.result.iterations,
        "max_slack": cycle.result.max_slack,
        "stop_s": cycle.result.stop_s,
        "message": cycle.result.message,
        "corridor": {"s": corridor.s.tolist(), "d_lb": corridor.d_lb.tolist(), "d_ub": corridor.d_ub.tolist(),
                     "blocked": corridor.blocked.tolist()},
        "path": {k: getattr(path, k).tolist() for k in ("s", "d", "x", "y", "yaw", "kappa")},
        "partition": {"lower": list(part.lower), "upper": list(part.upper), "risk": list(part.risk),
                      "blocked": list(part.blocked), "policy": part.policy},
        "timings_ms": {"dp": t.dp, "dg": t.dg, "bg": t.bg, "po": t.po, "total": t.total},
        "checks": {
            "inside_corridor": inside,
            "footprint_clear": footprint_clear(cycle, scenario, world),
            "max_abs_kappa": float(np.max(np.abs(path.kappa))),
            "kappa_limit": scenario.ego.vehicle.max_curvature,
        },
    }


def run(args: argparse.Namespace) -> int:
    scenario = scenario_arg(args.scenario)
    world = World(scenario)
    try:
        planner = Planner.for_scenario(scenario, policy=args.policy)
    except ValueError as err:
        raise CliError(str(err)) from None
    rng = np.random.default_rng(scenario.seed)
    objects = world.perceive(rng) if args.noisy else world.perceive(rng, noise=False)
    cycle = planner.step(objects, world.ego_state())
    out = cycle_json(cycle, scenario, world)
    if args.plot:
        from common.plotting import plot_cycle

        plot_cycle(cycle, scenario, planner.ref, world, args.plot)
    if args.json:
        print(json.dumps(out))
    else:
        t = out["timings_ms"]
        cost = "none" if out["cost"] is None else f"{out['cost']:.3f}"
        stop = "" if out["stop_s"] is None else f" stop_s={out['stop_s']:.2f}"
        print(f"{scenario.name}: {out['status']}{stop} cost={cost} iterations={out['iterations']} "
              f"dp={t['dp']:.2f} dg={t['dg']:.2f} bg={t['bg']:.2f} po={t['po']:.2f} total={t['total']:.2f} ms")
        print(f"partition: lower={out['partition']['lower']} upper={out['partition']['upper']} "
              f"risk={out['partition']['risk']} blocked={out['partition']['blocked']}")
        c = out["checks"]
        print(f"inside corridor: {c['inside_corridor']}  footprint clear: {c['footprint_clear']}  "
              f"max |κ| {c['max_abs_kappa']:.4f} ≤ {c['kappa_limit']:.4f}")
        if args.plot:
            print(f"wrote {args.plot}")
    return 0
