"""Perception faults and load: 200 vehicles and 500 pedestrians in one frame are cut to the
`max_obstacles` nearest, so every later stage sees a bounded scene (the cycle time is reported, not
asserted); a frame with no objects, and an ego far off its route (a reference path jump), stay finite."""

import time
from pathlib import Path

import numpy as np

from common.frenet import ReferencePath
from common.model import EgoState, ObjectKind, PerceivedObject, RoadLimits
from common.scenario import load_scenario
from composition.pipeline import Planner, PlannerConfig
from services.perception_proc import core as perception

SCENARIO = load_scenario(Path(__file__).parents[3] / "scenarios" / "paper_comparative.json")
CONFIG = PlannerConfig.for_vehicle(SCENARIO.ego.vehicle)
REF = ReferencePath(SCENARIO.reference_path.waypoints)
ROAD = RoadLimits(right=SCENARIO.road.right_limit, left=SCENARIO.road.left_limit)
EGO = EgoState(x=0.0, y=0.0, yaw=0.0, speed=5.0, steer=0.0, accel=0.0, stamp=0.0)


def crowd(n_vehicles: int = 200, n_pedestrians: int = 500, seed: int = 0) -> list[PerceivedObject]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_vehicles):
        out.append(PerceivedObject(id=f"v{i}", kind=ObjectKind.VEHICLE, x=float(rng.uniform(-10, 150)),
                                   y=float(rng.uniform(-12, 15)), yaw=float(rng.uniform(-np.pi, np.pi)),
                                   speed=float(rng.choice([0.0, rng.uniform(0, 10)])), length=4.5, width=1.8))
    for i in range(n_pedestrians):
        out.append(PerceivedObject(id=f"p{i}", kind=ObjectKind.PEDESTRIAN, x=float(rng.uniform(-10, 150)),
                                   y=float(rng.uniform(-12, 15)), yaw=float(rng.uniform(-np.pi, np.pi)),
                                   speed=float(rng.uniform(0, 1.5)), length=0.5, width=0.5))
    return out


def test_a_crowd_is_cut_to_the_nearest_max_obstacles():
    objects = crowd()
    t0 = time.perf_counter()
    scene = perception.process(objects, EGO, REF, ROAD, CONFIG.perception)
    dp_ms = (time.perf_counter() - t0) * 1e3
    kept = scene.static + scene.dynamic
    assert 0 < len(kept) <= CONFIG.perception.max_obstacles
    # distance-ranked: nothing dropped is nearer (in s) than the farthest kept
    by_id = {o.id: o for o in objects}
    members = {m for o in kept for m in o.members}
    s_kept = max(o.s for o in kept)
    dropped_near = [i for i, o in by_id.items() if i not in members and 0.0 <= o.x < min(s_kept, 20.0) - 5.0
                    and ROAD.right - 1 <= o.y <= ROAD.left + 1]
    assert not dropped_near, dropped_near[:5]
    planner = Planner.for_scenario(SCENARIO)
    out = planner.step(objects, EGO)
    assert len(out.scene.static) + len(out.scene.dynamic) <= CONFIG.perception.max_obstacles
    assert all(np.all(np.isfinite(a)) for a in (out.result.path.d, out.result.path.x, out.result.path.y))
    t = out.timings
    print(f"200 vehicles + 500 pedestrians: DP {dp_ms:.1f} ms; cycle DP {t.perception_proc:.1f} DG {t.decision:.1f} "
          f"BG {t.bounds:.1f} PO {t.optimizer:.1f} ms; {len(kept)} obstacles kept")


def test_max_obstacles_bounds_the_scene_for_any_limit():
    objects = crowd(60, 120, seed=1)
    for limit in (1, 5, 20):
        cfg = CONFIG.perception.model_copy(update={"max_obstacles": limit})
        scene = perception.process(objects, EGO, REF, ROAD, cfg)
        assert len(scene.static) + len(scene.dynamic) <= limit


def test_an_empty_frame_and_an_ego_far_off_the_route_stay_finite():
    empty = perception.process([], EGO, REF, ROAD, CONFIG.perception)
    assert empty.static == () and empty.dynamic == ()
    jumped = EgoState(x=80.0, y=40.0, yaw=1.0, speed=5.0, steer=0.0, accel=0.0, stamp=0.0)
    scene = perception.process(crowd(10, 10), jumped, REF, ROAD, CONFIG.perception)
    assert np.isfinite(scene.ego.s) and np.isfinite(scene.ego.d) and np.isfinite(scene.ego.phi)
    for o in scene.static + scene.dynamic:
        assert np.all(np.isfinite(o.outline)) and np.all(np.isfinite(o.points))
