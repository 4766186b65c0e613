"""Boundary Generator cycle: the corridor a cycle gets from its own, a held or no partition, open or closed."""

from __future__ import annotations

import numpy as np

from common.model import EgoFrenet, FrenetObstacle, FrenetScene, Grid, ObstacleKind, Partition, RoadLimits
from common.scenario import Vehicle
from services.bounds.config import BoundsConfig
from services.bounds.cycle import NO_PARTITION, CorridorSource, corridor_source, served_corridor
from services.bounds.follow import Serve

EGO = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
CFG = BoundsConfig()


def parked(oid: str, s: float, d: float) -> FrenetObstacle:
    box = np.array([[s - 2.5, d - 1.0], [s + 2.5, d - 1.0], [s + 2.5, d + 1.0], [s - 2.5, d + 1.0]])
    return FrenetObstacle(id=oid, kind=ObstacleKind.VEHICLE, members=(oid,), s=s, d=d, heading=0.0, speed=0.0,
                          vs=0.0, vd=0.0, outline=box, points=box, footprint=box, dynamic=False)


SCENE = FrenetScene(ego=EgoFrenet(s=0.0, d=0.0, phi=0.0, speed=5.0), static=(parked("car", 20.0, -1.2),),
                    dynamic=(), grid=Grid(0.0, 1.0, 40), road=RoadLimits(-2.5, 5.25))
PASS_LEFT = Partition(lower=("car",), upper=(), risk=(), blocked=(), policy="cost")


def test_the_partition_shapes_the_corridor_and_none_leaves_the_road_limits():
    own = served_corridor(SCENE, PASS_LEFT, EGO, CFG)
    none = served_corridor(SCENE, None, EGO, CFG)
    assert not own.blocked.any() and not none.blocked.any()
    beside = (own.s > 18.0) & (own.s < 22.0)
    assert np.all(own.d_lb[beside] > none.d_lb[beside] + 1.0)  # lifted above the parked car
    np.testing.assert_allclose(none.d_lb, none.d_lb[0])  # the road's right limit only
    none_explicit = served_corridor(SCENE, NO_PARTITION, EGO, CFG)
    np.testing.assert_array_equal(none.d_lb, none_explicit.d_lb)


def test_a_closed_corridor_blocks_every_knot_and_keeps_the_partitions_bounds():
    own = served_corridor(SCENE, PASS_LEFT, EGO, CFG)
    closed = served_corridor(SCENE, PASS_LEFT, EGO, CFG, closed=True)
    assert closed.blocked.all()
    np.testing.assert_array_equal(closed.d_lb, own.d_lb)
    np.testing.assert_array_equal(closed.d_ub, own.d_ub)


def test_the_diagnostics_say_when_a_corridor_is_held_or_closed():
    from services.bounds.cycle import serve_mode
    from services.bounds.follow import Serve

    assert serve_mode(Serve(7, (1, "dg-a"), PASS_LEFT), 0.1, 1.0) == ("", "")
    mode, note = serve_mode(Serve(7, (1, "dg-a"), PASS_LEFT, partition_cycle=5), 0.4, 1.0)
    assert mode == "holding" and "dg-a" in note and "cycle 5" in note and "0.4 s" in note
    mode, note = serve_mode(Serve(7, (1, "dg-a"), PASS_LEFT, closed=True), 1.3, 1.0)
    assert mode == "closed" and "1.3 s (> 1 s)" in note and "dg-a" in note
    assert "governor none" in serve_mode(Serve(7, None, None, closed=True), 2.0, 1.0)[1]


class _Ranked:
    def __init__(self, governor: str, epoch: int):
        self.governor, self.epoch = governor, epoch


def test_a_corridor_names_the_partition_it_follows_and_a_closed_one_no_governor():
    own = Serve(cycle=7, rank=(2, "g"), partition=_Ranked("g", 2))
    held = Serve(cycle=9, rank=(2, "g"), partition=_Ranked("g", 2), partition_cycle=7)
    closed = Serve(cycle=12, rank=(3, "h"), partition=_Ranked("h", 3), closed=True)
    assert corridor_source(own) == CorridorSource("g", 2, None)
    assert corridor_source(held) == CorridorSource("g", 2, 7)
    assert corridor_source(closed) == CorridorSource("", 3)  # closed: no governor's, at the rank it was closed under
    assert corridor_source(Serve(cycle=1, rank=None, partition=None)) == CorridorSource("", 0)  # none ever spoke
