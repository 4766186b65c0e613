"""Where a drive came to rest while its paths were withheld (`ClosedLoopConfig.path_outage`): inside the band of a
car that then passed it, and whether the minimal-risk stop had a way out of it (`fcp bench outage`).

A rest is "in a band" when, with the ego standing (speed below `AT_REST`) inside the outage, a moving vehicle
passes it closer across than the half widths plus the tracker's lateral clearance while the two overlap along s —
the car that stands on its passing line. The minimal-risk stop's kind at the outage's start (the last path, the
obstacles as planned with; `services.tracker.minimal_risk`) says whether a rest outside every band was reachable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.model import EgoState
from common.scenario import Scenario
from composition.closed_loop import PathOutage, SimOutcome
from services.tracker.config import TrackerConfig
from services.tracker.core import stop_point
from services.tracker.minimal_risk import RestKind, minimal_risk_stop
from simulation.world import MotionKind, World

AT_REST = 0.05
"""The ego stands below this speed [m/s]."""
MOVING = 0.5
"""A vehicle moves above this speed [m/s]."""


@dataclass(frozen=True)
class BandRest:
    """The drive's rests in the outage: `in_band` whether one was in a passing car's band (`car` the first such),
    `way_out` the minimal-risk stop's kind at the outage's start (IN_PLACE: no rest outside the bands reachable)."""

    in_band: bool
    way_out: str | None
    car: str | None = None

    @property
    def avoidable(self) -> bool:
        """In a band although a rest outside every band was reachable."""
        return self.in_band and self.way_out not in (None, RestKind.IN_PLACE.value)


def band_rest(scenario: Scenario, seed: int, outage: PathOutage, outcome: SimOutcome) -> BandRest:
    """The drive's `BandRest` (the outcome with its cycles: `run_closed_loop(..., keep_cycles=True)`)."""
    t, x, y, _, speed = (outcome.states[:, i] for i in range(5))
    window = (t >= outage.start) & (t <= outage.start + outage.duration)
    car = car_passing_at_rest(scenario, seed, t[window], x[window], y[window], speed[window])
    return BandRest(car is not None, _way_out(scenario, outage, outcome), car)


def car_passing_at_rest(scenario: Scenario, seed: int | None, t: np.ndarray, x: np.ndarray, y: np.ndarray,
                        speed: np.ndarray) -> str | None:
    """The first moving vehicle that passes the ego inside its band while it stands (speed below `AT_REST`),
    over the ego's states at times `t` [s] (ascending, the world's clock) and places (x, y) [m]; None if none.
    The others do not react to the ego, so the world is replayed without it (`World(scenario, seed)`)."""
    rest = speed < AT_REST
    if not rest.any():
        return None
    world = World(scenario, seed=seed)
    veh = scenario.ego.vehicle
    clearance = TrackerConfig.for_vehicle(veh).lateral_clearance
    ref = world.ref
    for ti, xi, yi in zip(t[rest], x[rest], y[rest]):
        world.step(max(float(ti) - world.t, 0.0))
        s_e, d_e = (float(v) for v in ref.to_frenet(np.array([xi, yi])))
        for ob in world.true_obstacles():
            if ob.motion is MotionKind.STATIC or ob.speed < MOVING:
                continue
            s_o, d_o = (float(v) for v in ref.to_frenet(np.array([ob.x, ob.y])))
            along = abs(s_o - s_e) < 0.5 * (veh.length + ob.length)
            across = abs(d_o - d_e) < 0.5 * (veh.width + ob.width) + clearance
            if along and across:
                return str(ob.id)
    return None


def _way_out(scenario: Scenario, outage: PathOutage, outcome: SimOutcome) -> str | None:
    """The minimal-risk stop's kind from the last cycle before the outage (cycle i is planned at i/rate_hz), None
    without one."""
    i = math.ceil(outage.start * scenario.perception.rate_hz - 1e-9) - 1
    if i < 0 or i >= len(outcome.cycles):
        return None
    cycle = outcome.cycles[i]
    k = int(np.searchsorted(outcome.states[:, 0], outage.start, side="right")) - 1
    _, x, y, yaw, speed = outcome.states[max(k, 0), :5]
    ego = EgoState(x=float(x), y=float(y), yaw=float(yaw), speed=float(speed))
    veh = scenario.ego.vehicle
    rest = minimal_risk_stop(cycle.result.path, ego, veh, TrackerConfig.for_vehicle(veh), cycle.scene.dynamic,
                             cycle.scene.static, i and outage.start - i / scenario.perception.rate_hz,
                             stop_point(cycle.result, cycle.corridor.first_blocked_s))
    return rest.kind.value
