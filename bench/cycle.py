"""`fcp bench cycle`: one planning cycle DP → DG → BG → PO in process, in a crowded street.

The street is the paper_comparative road with 20 vehicles (parked on both edges, oncoming in
the left lane) and 30 pedestrians (on the sidewalk and crossing), within perception range for
the run (`objects_perceived_min` says how many were). The ego moves along its own plan 0.1 s
per cycle at SPEED and the world with it, so
every cycle warm-starts from the previous path as in a running planner. Timed per stage (the
pipeline's own StageTimings) and around `Planner.step`; one thread.

`--drive F` (repeatable) drives scenario F in the closed loop instead (`fcp sim`, `--seeds` noise seeds) and
times each cycle by the path's status: p50/p99/max of the BLOCKED cycles against the open ones (OPTIMAL,
SLACKED), the largest |κ| of any path the tracker received against the car's limit, and where the car stopped
against the first blocked s. `--drive wall` is paper_comparative's road blocked wall to wall at s = 60 m
(`wall_road`), whose every cycle is BLOCKED: its open reference is the same road without the wall.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

from bench.harness import SCENARIOS, percentiles, rerun_single_threaded, single_threaded
from bench.optimizer import _drive
from bench.runs import _Timed
from common import strict_json
from common.model import PathStatus, StageTimings
from common.scenario import Obstacle, Scenario, load_scenario
from composition.closed_loop import run_closed_loop
from composition.pipeline import Planner
from simulation.world import World

WALL_S = 60.0
"""Where `wall_road` blocks the road [m]."""

WARMUP_CYCLES = 3
SPEED = 3.0
"""Ego speed along its plan [m/s]: slow enough that the whole crowd stays in range."""


def register_bench(verbs: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = verbs.add_parser("cycle", help="DP+DG+BG+PO in process, 20 vehicles + 30 pedestrians")
    p.add_argument("--cycles", type=int, default=150, help="timed planning cycles")
    p.add_argument("--vehicles", type=int, default=20, help="vehicles in the street")
    p.add_argument("--pedestrians", type=int, default=30, help="pedestrians in the street")
    p.add_argument("--seed", type=int, default=0, help="seed of the layout")
    p.add_argument("--drive", action="append", metavar="F", help="drive scenario F (or 'wall') in the closed loop "
                   "and time its cycles by status instead (repeat for more)")
    p.add_argument("--seeds", type=int, default=3, help="with --drive: noise seeds per scenario [%(default)s]")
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


def wall_road(at: float = WALL_S) -> Scenario:
    """paper_comparative's road blocked wall to wall at s = `at` [m]: a vehicle-sized box across it, 1 m along s
    and wider than the road, so that no gap fits and the governor blocks it."""
    base = load_scenario(SCENARIOS / "paper_comparative.json")
    right, left = base.road.right_limit, base.road.left_limit
    wall = Obstacle.model_validate({"id": "wall", "kind": "vehicle", "length": left - right + 1.0, "width": 1.0,
                                    "frenet": {"s": at, "d": 0.5 * (right + left), "heading": math.pi / 2}})
    return base.model_copy(update={"name": "wall_road", "obstacles": [*base.obstacles, wall], "randomize": None})


def drive(scenario: Scenario, seeds: int) -> dict[str, Any]:
    """The scenario driven in the closed loop with `seeds` noise seeds: cycle times by status, the largest |κ| of
    the paths the tracker received, the stop against the first blocked s, collisions."""
    by: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}  # the same cycles' CPU time (this thread's): without a busy machine's waits
    kappa, stops, collisions, received = 0.0, [], 0, 0
    for seed in range(seeds):
        timed = _Timed(Planner.for_scenario(scenario))
        outcome = run_closed_loop(scenario, timed, seed=scenario.seed + seed, keep_cycles=True)
        collisions += int(outcome.report.collision)
        for c, cpu_s in zip(outcome.cycles, timed.cpu_times, strict=True):
            by.setdefault(c.result.status.value, []).append(c.timings.total)
            cpu.setdefault(c.result.status.value, []).append(1e3 * cpu_s)
            kappa = max(kappa, float(np.max(np.abs(c.result.path.kappa))))
            received += 1
        blocked = [c.corridor.first_blocked_s for c in outcome.cycles if c.corridor.first_blocked_s is not None]
        if blocked:
            end = outcome.cycles[-1].scene.ego.s
            stops.append({"seed": scenario.seed + seed, "rest_s": float(end), "first_blocked_s": float(min(blocked))})
    open_ms = by.get("optimal", []) + by.get("slacked", [])
    stats = {status: percentiles(ms) for status, ms in by.items()}
    out: dict[str, Any] = {"scenario": scenario.name, "seeds": seeds, "cycles": {k: len(v) for k, v in by.items()}, "by_status": stats,
           "open": percentiles(open_ms), "cpu_by_status": {status: percentiles(ms) for status, ms in cpu.items()},
           "cpu_open": percentiles(cpu.get("optimal", []) + cpu.get("slacked", [])), "paths": received,
           "max_abs_kappa": kappa,
           "kappa_limit": scenario.ego.vehicle.max_curvature, "stops": stops, "collisions": collisions}
    if "blocked" in stats and open_ms:
        out["blocked_p50_over_open_p50"] = stats["blocked"]["p50_ms"] / out["open"]["p50_ms"]
        out["cpu_blocked_p50_over_open_p50"] = out["cpu_by_status"]["blocked"]["p50_ms"] / out["cpu_open"]["p50_ms"]
    return out


def _argv(args: argparse.Namespace) -> list[str]:
    drives = [x for d in (args.drive or []) for x in ("--drive", d)]
    return ["bench", "cycle", "--cycles", str(args.cycles), "--vehicles", str(args.vehicles),
            "--pedestrians", str(args.pedestrians), "--seed", str(args.seed), "--seeds", str(args.seeds),
            *drives] + (["--json"] if args.json else [])


def run_drives(args: argparse.Namespace) -> int:
    from common.usage import scenario_arg

    results = []
    for name in args.drive:
        if name == "wall":
            sc = wall_road()
            result = drive(sc, args.seeds)
            reference = drive(load_scenario(SCENARIOS / "paper_comparative.json"), args.seeds)
            result["open_reference"] = {"scenario": reference["scenario"], **reference["open"]}
            result["cpu_open_reference"] = reference["cpu_open"]
            if "blocked" in result["by_status"]:
                result["blocked_p50_over_open_p50"] = (result["by_status"]["blocked"]["p50_ms"]
                                                       / reference["open"]["p50_ms"])
                result["cpu_blocked_p50_over_open_p50"] = (result["cpu_by_status"]["blocked"]["p50_ms"]
                                                           / reference["cpu_open"]["p50_ms"])
        else:
            result = drive(scenario_arg(name), args.seeds)
        results.append(result)
    if args.json:
        print(strict_json.dumps(results))
        return 0
    for r in results:
        print(f"{r['scenario']} ({r['seeds']} seeds): cycles {r['cycles']}, collisions {r['collisions']}")
        for status, st in r["by_status"].items():
            c = r["cpu_by_status"][status]
            print(f"  {status:9s} p50 {st['p50_ms']:7.3f}  p99 {st['p99_ms']:7.3f}  max {st['max_ms']:7.3f} ms  "
                  f"(CPU p50 {c['p50_ms']:7.3f}  p99 {c['p99_ms']:7.3f}  max {c['max_ms']:7.3f} ms)")
        ref = r.get("open_reference", r["open"])
        if "blocked_p50_over_open_p50" in r:
            print(f"  blocked p50 / open p50 ({ref.get('scenario', r['scenario'])}: {ref['p50_ms']:.3f} ms) = "
                  f"{r['blocked_p50_over_open_p50']:.2f}, in CPU time {r['cpu_blocked_p50_over_open_p50']:.2f}")
        print(f"  max |κ| of the {r['paths']} paths received {r['max_abs_kappa']:.4f} (limit {r['kappa_limit']:.4f})")
        for st in r["stops"]:
            print(f"  seed {st['seed']}: at rest at s = {st['rest_s']:.2f} m, first blocked s {st['first_blocked_s']:.2f} m")
    return 0


def run(args: argparse.Namespace) -> int:
    from common.usage import UsageError

    if not single_threaded():
        return rerun_single_threaded(_argv(args))
    if args.cycles < 1 or args.vehicles < 0 or args.pedestrians < 0 or args.seeds < 1:
        raise UsageError("need --cycles ≥ 1, --seeds ≥ 1 and non-negative counts")
    if args.drive:
        return run_drives(args)
    scenario = crowded_street(args.vehicles, args.pedestrians, args.seed)
    world = World(scenario)
    planner = Planner.for_scenario(scenario)
    speed = SPEED
    dt = 1.0 / scenario.perception.rate_hz
    total, perceived, statuses = [], [], []
    stages: dict[str, list[float]] = {name: [] for name in StageTimings().by_stage()}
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
