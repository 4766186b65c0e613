"""`fcp bench cycle`: one planning cycle DP → DG → BG → PO in process, in a crowded street.

The street is the paper_comparative road with 20 vehicles (parked on both edges, oncoming in
the left lane) and 30 pedestrians (on the sidewalk and crossing), within perception range for
the run (`objects_perceived_min` says how many were). The ego moves along its own plan 0.1 s
per cycle at SPEED and the world with it, so
every cycle warm-starts from the previous path as in a running planner. Timed per stage (the
pipeline's own StageTimings) and around `Planner.step`; one thread.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from bench.harness import SCENARIOS, percentiles, rerun_single_threaded, single_threaded
from bench.optimizer import _drive
from common import strict_json
from common.model import PathStatus
from common.scenario import Obstacle, Scenario, load_scenario
from runtime.pipeline import Planner
from services.vehicle_bridge.sim import World

WARMUP_CYCLES = 3
SPEED = 3.0
"""Ego speed along its plan [m/s]: slow enough that the whole crowd stays in range."""


def register_bench(verbs: argparse._SubParsersAction) -> None:
    p = verbs.add_parser("cycle", help="DP+DG+BG+PO in process, 20 vehicles + 30 pedestrians")
    p.add_argument("--cycles", type=int, default=150, help="timed planning cycles")
    p.add_argument("--vehicles", type=int, default=20, help="vehicles in the street")
    p.add_argument("--pedestrians", type=int, default=30, help="pedestrians in the street")
    p.add_argument("--seed", type=int, default=0, help="seed of the layout")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(run=run)


def crowded_street(vehicles: int, pedestrians: int, seed: int) -> Scenario:
    """paper_comparative's road and ego with `vehicles` + `pedestrians` at s ∈ [12, 95] m (all in range)."""
    base = load_scenario(SCENARIOS / "paper_comparative.json")
    rng = np.random.default_rng(seed)
    right, left = base.road.right_limit, base.road.left_limit
    obstacles: list[Obstacle] = []
    for i in range(vehicles):
        s = 12.0 + 78.0 * (i + rng.uniform(0.2, 0.8)) / max(vehicles, 1)
        role = i % 3
        if role == 0:  # parked on the right edge, partly in the lane
            pose = {"s": s, "d": right + 0.6, "heading": float(rng.normal(0, 0.03))}
            motion = None
        elif role == 1:  # oncoming in the left lane
            pose = {"s": s + 5.0, "d": 3.5, "heading": math.pi}
            motion = {"type": "follow_lane", "speed": float(rng.uniform(1.0, 3.0))}
        else:  # parked on the left edge
            pose = {"s": s, "d": left - 0.4, "heading": math.pi + float(rng.normal(0, 0.03))}
            motion = None
        obstacles.append(Obstacle.model_validate(
            {"id": f"veh_{i}", "kind": "vehicle", "frenet": pose, "length": 4.6, "width": 1.9, "motion": motion}))
    for i in range(pedestrians):
        s = float(rng.uniform(12.0, 95.0))
        if i % 3 == 0:  # crossing from the right sidewalk
            pose = {"s": s, "d": right - 1.0, "heading": math.pi / 2}
            motion = {"type": "constant_velocity", "speed": float(rng.uniform(0.5, 1.2))}
        else:  # standing on a sidewalk, in small groups
            side = right - rng.uniform(0.3, 1.2) if i % 2 else left + rng.uniform(0.3, 1.2)
            pose = {"s": s, "d": float(side), "heading": 0.0}
            motion = None
        obstacles.append(Obstacle.model_validate(
            {"id": f"ped_{i}", "kind": "pedestrian", "frenet": pose, "motion": motion}))
    return base.model_copy(update={"name": "crowded_street", "obstacles": obstacles, "randomize": None})


def _argv(args: argparse.Namespace) -> list[str]:
    return ["bench", "cycle", "--cycles", str(args.cycles), "--vehicles", str(args.vehicles),
            "--pedestrians", str(args.pedestrians), "--seed", str(args.seed)] + (["--json"] if args.json else [])


def run(args: argparse.Namespace) -> int:
    from common.usage import UsageError

    if not single_threaded():
        return rerun_single_threaded(_argv(args))
    if args.cycles < 1 or args.vehicles < 0 or args.pedestrians < 0:
        raise UsageError("need --cycles ≥ 1 and non-negative counts")
    scenario = crowded_street(args.vehicles, args.pedestrians, args.seed)
    world = World(scenario)
    planner = Planner.for_scenario(scenario)
    speed = SPEED
    dt = 1.0 / scenario.perception.rate_hz
    total, stages, perceived, statuses = [], {"dp": [], "dg": [], "bg": [], "po": []}, [], []
    for i in range(WARMUP_CYCLES + args.cycles):
        objects = world.perceive(noise=True)
        ego = world.ego_state()
        t0 = time.perf_counter()
        cycle = planner.step(objects, ego)
        elapsed = 1e3 * (time.perf_counter() - t0)
        if i >= WARMUP_CYCLES:
            total.append(elapsed)
            for name, times in stages.items():
                times.append(getattr(cycle.timings, name))
            perceived.append(len(objects))
            statuses.append(cycle.result.status)
        _drive(world, planner, speed * dt, speed)
    out = {
        **percentiles(total),
        "stages": {name: percentiles(ms) for name, ms in stages.items()},
        "cycles": args.cycles,
        "vehicles": args.vehicles,
        "pedestrians": args.pedestrians,
        "objects_perceived_min": int(min(perceived)),
        "solver": planner.solver.name,
        "fallbacks": sum(s is PathStatus.FALLBACK for s in statuses),
        "threads": 1,
    }
    if args.json:
        print(strict_json.dumps(out))
        return 0
    print(f"cycle ({args.cycles} cycles, {args.vehicles} vehicles + {args.pedestrians} pedestrians, "
          f"≥ {out['objects_perceived_min']} objects perceived, solver {out['solver']}):")
    print(f"  total p50 {out['p50_ms']:.3f}  p99 {out['p99_ms']:.3f}  max {out['max_ms']:.3f} ms")
    for name, s in out["stages"].items():
        print(f"  {name}    p50 {s['p50_ms']:.3f}  p99 {s['p99_ms']:.3f}  max {s['max_ms']:.3f} ms")
    return 0
