"""The run metrics' collision verdicts against CommonRoad's collision checker (commonroad-drivability-checker), on
FCP's drive of every scenario of ../shared/commonroad/ (the CommonRoad venv: `.ci/run` runs this file there).

Each scenario is driven in the closed loop as `fcp sim` drives it. CommonRoad's own verdict on the drive (its
solution checker on the drive written as a solution) must equal the run report's. The drives collide with
nothing, so the referees are also set on the drive moved sideways and along its heading (±0.5 to ±4 m, ±6 m),
and on probes, the ego's box on a 1.5 m grid around every obstacle at the start: at every time step of the
scenario the ego's box against the obstacles, our separating-axis test on our conversion of the scenario
(`common.commonroad`, moved by the simulated world) against CommonRoad's checker on the file itself; and
`common.metrics.evaluate` on each moved drive against CommonRoad's first colliding step.
Where the file's obstacles are polygons, the conversion keeps their smallest box: ours then holds every
collision CommonRoad finds (and may find more, never fewer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad")
pytest.importorskip("commonroad_dc")

from commonroad_dc import pycrcc
from commonroad_dc.collision.collision_detection.pycrcc_collision_dispatch import (
    create_collision_checker,
)

from bench.baselines import make_planner
from common import commonroad
from common.frenet import ReferencePath
from common.geometry import box_corners, convex_overlaps
from common.metrics import ObstacleFootprint, PlannerStats, RunLog, evaluate
from composition.closed_loop import run_closed_loop
from simulation.world import World

SHARED = Path(__file__).resolve().parents[3] / "shared" / "commonroad"
FILES = sorted(SHARED.glob("*.xml"))
LONGEST = 10.0  # [s] of a drive: ZAM_Loading_Bay's time limit is 1000 s (3 min of simulation), its first 10 s here
SIDEWAYS = (-4.0, -2.0, -1.0, -0.5, 0.5, 1.0, 2.0, 4.0)  # [m] the drive moved to the ego's left (+) or right
ALONG = (-6.0, 6.0)  # [m] moved back (−) or ahead along the ego's heading
PROBE = np.arange(-3.0, 3.01, 1.5)  # [m] the probes' grid around each obstacle's centre, along x and y
STATS = PlannerStats(cycles=0, plan_ms_p50=0.0, plan_ms_max=0.0, fallbacks=0)


@dataclass
class Checked:
    report_collision: bool  # the run report of the drive
    commonroad_collision: bool  # CommonRoad's solution checker on the drive
    steps: int  # boxes checked: (time step, moved drive) pairs and probes
    commonroad_hits: int  # of which CommonRoad finds colliding
    ours_only: int  # colliding by our test only
    commonroad_only: int  # colliding by CommonRoad's only
    first: list[tuple[float | None, float | None]]  # per moved drive: (evaluate's first collision, CommonRoad's) [s]
    polygons: bool  # the file's obstacles include polygons (our boxes hold them)


def _check(path: Path, tmp: Path) -> Checked:
    conversion = commonroad.convert(path)
    scenario = conversion.scenario
    if scenario.time_limit > LONGEST:
        scenario = scenario.model_copy(update={"time_limit": LONGEST})
    drive = run_closed_loop(scenario, make_planner("fcp", scenario, seed=0))
    solution = tmp / f"{path.stem}.solution.xml"
    commonroad.write_solution(scenario, drive.states, solution)
    verdict = commonroad.check_solution(path, solution)

    cr, _ = commonroad.read(path)
    checker = create_collision_checker(cr)
    ks = commonroad.ks_states(scenario, drive.states)  # the drive at the scenario's time steps (the ego's centre)
    world = World(scenario)  # the obstacles as the closed loop moved them, at the same steps
    obstacles = []
    for i, state in enumerate(ks):
        if i:
            world.step(cr.dt)
        obstacles.append([ObstacleFootprint(o.id, o.kind.value, o.footprint) for o in world.true_obstacles()])
    veh, ref = scenario.ego.vehicle, ReferencePath(scenario.reference_path.waypoints)
    out = Checked(drive.report.collision, verdict["collision"], 0, 0, 0, 0, [],
                  any(type(o.obstacle_shape).__name__ == "Polygon" for o in cr.obstacles))

    def compare(step: int, x: float, y: float, yaw: float, obs: list[ObstacleFootprint]) -> bool:
        """CommonRoad's verdict on the ego's box at (x, y, yaw) at `step`, counted against ours."""
        theirs = checker.time_slice(step).collide(pycrcc.RectOBB(0.5 * veh.length, 0.5 * veh.width, yaw, x, y))
        ego = box_corners(x, y, yaw, veh.length, veh.width)
        ours = bool(obs) and bool(convex_overlaps(np.repeat(ego[None], len(obs), axis=0),
                                                  np.array([o.corners for o in obs])).any())
        out.steps += 1
        out.commonroad_hits += theirs
        out.ours_only += ours and not theirs
        out.commonroad_only += theirs and not ours
        return bool(theirs)

    start = ks[0]
    for ob in obstacles[0]:
        cx, cy = ob.corners.mean(axis=0)
        for dx in PROBE:
            for dy in PROBE:
                compare(start.time_step, cx + dx, cy + dy, float(start.orientation), obstacles[0])
    moves = [(0.0, side) for side in SIDEWAYS] + [(along, 0.0) for along in ALONG]
    for along, side in moves:
        log, first_cr = RunLog(), None
        for state, obs in zip(ks, obstacles, strict=True):
            yaw = float(state.orientation)
            c, s = math.cos(yaw), math.sin(yaw)
            x, y = state.position[0] + along * c - side * s, state.position[1] + along * s + side * c
            if compare(state.time_step, x, y, yaw, obs) and first_cr is None:
                first_cr = state.time_step * cr.dt
            log.add(state.time_step * cr.dt, x, y, yaw, float(state.velocity), obs, True)
        hit = evaluate(log, scenario, ref, "moved", STATS).first_collision
        out.first.append((None if hit is None else hit.t, first_cr))
    return out


@pytest.fixture(scope="module")
def checked(tmp_path_factory) -> dict[str, Checked]:
    tmp = tmp_path_factory.mktemp("crossed")
    return {p.name: _check(p, tmp) for p in FILES}


def test_every_shared_scenario_is_checked_and_collisions_are_exercised(checked):
    assert len(FILES) >= 6 and set(checked) == {p.name for p in FILES}
    hits = sum(c.commonroad_hits for c in checked.values())
    steps = sum(c.steps for c in checked.values())
    assert hits >= 200 and steps - hits >= 2000, (hits, steps)  # both verdicts, many times over


@pytest.mark.parametrize("name", [p.name for p in FILES])
def test_the_run_reports_collision_verdict_is_commonroads(name, checked):
    c = checked[name]
    assert c.report_collision == c.commonroad_collision
    assert c.commonroad_only == 0, f"{c.commonroad_only} colliding steps CommonRoad finds and we do not"
    if not c.polygons:  # the same rectangles on both sides: the same verdict at every step
        assert c.ours_only == 0, f"{c.ours_only} colliding steps we find and CommonRoad does not"
        assert all(ours == theirs for ours, theirs in c.first), c.first
    else:  # our boxes hold CommonRoad's polygons: a collision found no later
        assert all(theirs is None or (ours is not None and ours <= theirs) for ours, theirs in c.first), c.first
