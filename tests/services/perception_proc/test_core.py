"""Data Processor core: Frenet boxes, pedestrian clusters and hulls, static/dynamic split, range and count limits."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from sklearn.cluster import DBSCAN

from common.frenet import ReferencePath
from common.model import EgoState, ObjectKind, ObstacleKind, PerceivedObject
from common.scenario import load_scenario
from services.perception_proc.config import PerceptionConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scene_helpers import (
    CFG,
    CURVED,
    DEFAULTS,
    ROAD,
    SCENARIOS,
    STRAIGHT,
    assert_edge_points,
    box_corners,
    by_id,
    inside_convex,
    obj,
    ped,
    run,
)


# -- configuration -----------------------------------------------------------------------
def test_config_defaults_rejects_unknown_fields_and_is_frozen():
    assert (DEFAULTS.ds, DEFAULTS.horizon, DEFAULTS.longitudinal_buffer, DEFAULTS.lateral_buffer) == (1.0, 100, 0.75, 0.5)
    with pytest.raises(ValidationError):
        PerceptionConfig(dbscan_epsilon=1.0)
    with pytest.raises(ValidationError):
        PerceptionConfig(edge_spacing=0.0)
    with pytest.raises(ValidationError):
        CFG.ds = 2.0  # type: ignore[misc]


def test_scaled_multiplies_lengths_and_speeds_only():
    small = CFG.scaled(0.1)
    scaled = {
        "ds", "longitudinal_buffer", "lateral_buffer", "pedestrian_buffer", "edge_spacing", "vertex_spacing",
        "dbscan_eps", "rear_range", "static_speed_threshold", "static_gate", "lateral_speed_threshold",
        "lane_change_width",
    }  # fmt: skip
    for name in PerceptionConfig.model_fields:
        want = 0.1 * getattr(CFG, name) if name in scaled else getattr(CFG, name)
        assert getattr(small, name) == pytest.approx(want), name
    with pytest.raises(ValueError):
        CFG.scaled(0.0)


# -- ego and empty input -----------------------------------------------------------------
@pytest.mark.parametrize("objects", [[], ()], ids=["list", "tuple"])
def test_empty_object_list_gives_an_empty_scene(objects):
    ego = EgoState(x=12.0, y=-0.7, yaw=0.1, speed=3.0)
    scene = run(objects, ego=ego)
    assert scene.static == () and scene.dynamic == ()
    assert scene.ego.s == pytest.approx(12.0) and scene.ego.d == pytest.approx(-0.7)
    assert scene.ego.phi == pytest.approx(0.1) and scene.ego.speed == 3.0
    assert (scene.grid.s0, scene.grid.ds, scene.grid.n) == (pytest.approx(12.0), 1.0, 100)
    assert scene.road == ROAD


def test_ego_frenet_on_the_curve():
    s, d, phi = 47.0, 1.2, -0.15
    x, y = CURVED.to_cartesian(s, d)
    ego = EgoState(x=float(x), y=float(y), yaw=float(CURVED.map_yaw(phi, s)), speed=4.0)
    scene = run([], CURVED, ego=ego)
    assert (scene.ego.s, scene.ego.d, scene.ego.phi) == pytest.approx((s, d, phi), abs=1e-6)
    assert scene.grid.s0 == pytest.approx(s, abs=1e-6)


# -- vehicles ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("heading", "foot_half", "buffer"),
    [(0.0, (2.25, 0.9), (3.0, 0.5)), (math.pi, (2.25, 0.9), (3.0, 0.5)), (math.pi / 2, (0.9, 2.25), (0.5, 3.0))],
    ids=["along", "against", "across"],
)
def test_vehicle_box_extents_on_a_straight_path(heading, foot_half, buffer):
    s_half, d_half = foot_half[0] + buffer[0], foot_half[1] + buffer[1]
    scene = run([obj("car", 30.0, -1.0, heading=heading)])
    (o,) = scene.static
    assert o.kind == ObstacleKind.VEHICLE and o.members == ("car",) and not o.dynamic
    assert (o.s, o.d) == pytest.approx((30.0, -1.0))
    assert (o.s_min, o.s_max) == pytest.approx((30.0 - s_half, 30.0 + s_half))
    assert (o.d_min, o.d_max) == pytest.approx((-1.0 - d_half, -1.0 + d_half))
    assert o.outline.shape == (4, 2)
    # every point on the buffered box boundary
    on_s = np.isclose(np.abs(o.points[:, 0] - 30.0), s_half)
    on_d = np.isclose(np.abs(o.points[:, 1] + 1.0), d_half)
    assert np.all(on_s | on_d)
    assert_edge_points(o, CFG.edge_spacing)
    np.testing.assert_allclose(np.abs(o.footprint[:, 0] - 30.0), foot_half[0], atol=1e-9)
    np.testing.assert_allclose(np.abs(o.footprint[:, 1] + 1.0), foot_half[1], atol=1e-9)


def test_outlines_are_counter_clockwise():
    scene = run([obj("car", 30.0, 1.0, heading=0.4), obj("car2", 50.0, 1.0, heading=math.pi - 0.2)])
    for o in scene.obstacles:
        x, y = o.outline[:, 0], o.outline[:, 1]
        assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def _boundary_distance(p: np.ndarray, o: PerceivedObject, long_buf: float, lat_buf: float) -> np.ndarray:
    """Distance of map-frame points to the boundary of the buffered box [m]."""
    a, b = 0.5 * o.length + long_buf, 0.5 * o.width + lat_buf
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    rel = p - [o.x, o.y]
    lx, ly = np.abs(rel @ [c, s]), np.abs(rel @ [-s, c])
    outside = np.hypot(np.maximum(lx - a, 0.0), np.maximum(ly - b, 0.0))
    return np.where((lx <= a) & (ly <= b), np.minimum(a - lx, b - ly), outside)


def _polyline_distance(q: np.ndarray, closed: np.ndarray) -> np.ndarray:
    """Distance of points q to the closed polyline through `closed` [m]."""
    a, b = closed, np.roll(closed, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("qij,ij->qi", q[:, None, :] - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
    foot = a + t[..., None] * ab
    return np.min(np.linalg.norm(q[:, None, :] - foot, axis=2), axis=1)


@pytest.mark.parametrize(
    ("s", "d", "heading"),
    [(52.0, -0.6, 0.0), (44.0, 3.5, math.pi), (60.0, 1.0, 0.3), (31.0, -1.0, 0.0)],
    ids=["parked_on_curve", "oncoming_on_curve", "skewed", "curve_entry"],
)
def test_boxes_on_the_curved_road_follow_the_cartesian_box(s, d, heading):
    car = obj("car", s, d, heading=heading, length=4.6, width=1.9, ref=CURVED)
    (o,) = run([car], CURVED).obstacles
    # the points map back onto the Cartesian buffered box edges ...
    back = CURVED.to_cartesian(o.points[:, 0], o.points[:, 1])
    assert np.max(_boundary_distance(back, car, 3.0, 0.5)) <= 0.05
    outline = CURVED.to_cartesian(o.outline[:, 0], o.outline[:, 1])
    np.testing.assert_allclose(outline, box_corners(car, 3.0, 0.5), atol=1e-6)
    footprint = CURVED.to_cartesian(o.footprint[:, 0], o.footprint[:, 1])
    np.testing.assert_allclose(footprint, box_corners(car), atol=1e-6)
    # ... and the true edges, densely sampled, are followed by the Frenet point polygon
    corners = box_corners(car, 3.0, 0.5)
    u = np.linspace(0.0, 1.0, 50)[:, None, None]
    dense = (corners + u * (np.roll(corners, -1, axis=0) - corners)).reshape(-1, 2)
    ds, dd = CURVED.to_frenet(dense)
    assert np.max(_polyline_distance(np.c_[ds, dd], o.points)) <= 0.05


def test_without_edge_vertices_a_long_box_edge_bows_off_its_frenet_chord():
    """Why `vertex_spacing` exists: corners alone miss ≈ ℓ²κ/8 ≈ 0.5 m of the parked car on the curve."""
    car = obj("car", 52.0, -0.6, length=4.6, width=1.9, ref=CURVED)
    (o,) = run([car], CURVED, PerceptionConfig(longitudinal_buffer=3.0, vertex_spacing=100.0)).obstacles
    back = CURVED.to_cartesian(o.points[:, 0], o.points[:, 1])
    assert np.max(_boundary_distance(back, car, 3.0, 0.5)) > 0.3


# -- pedestrians -------------------------------------------------------------------------
def test_lone_pedestrian_gets_its_own_small_box():
    scene = run([ped("p1", 40.0, 4.0), ped("p2", 70.0, -2.0)])
    assert [o.id for o in scene.static] == ["p1", "p2"]
    for o, (s, d) in zip(scene.static, [(40.0, 4.0), (70.0, -2.0)]):
        assert o.kind == ObstacleKind.PEDESTRIAN and o.members == (o.id,)
        assert (o.s_min, o.s_max, o.d_min, o.d_max) == pytest.approx((s - 0.75, s + 0.75, d - 0.75, d + 0.75))
        assert_edge_points(o, CFG.edge_spacing)


def test_close_pedestrians_form_one_cluster_with_a_hull():
    peds = [ped("b", 40.0, 4.0), ped("a", 41.0, 4.3), ped("c", 41.8, 3.6), ped("far", 60.0, 4.0)]
    scene = run(peds)
    obstacles = by_id(scene)
    assert set(obstacles) == {"cluster:a+b+c", "far"}
    cluster = obstacles["cluster:a+b+c"]
    assert cluster.kind == ObstacleKind.PEDESTRIAN_CLUSTER and cluster.members == ("a", "b", "c")
    assert (cluster.s, cluster.d) == pytest.approx((np.mean([40.0, 41.0, 41.8]), np.mean([4.0, 4.3, 3.6])))
    assert (cluster.s_min, cluster.s_max) == pytest.approx((40.0 - 0.75, 41.8 + 0.75))
    assert (cluster.d_min, cluster.d_max) == pytest.approx((3.6 - 0.75, 4.3 + 0.75))
    assert_edge_points(cluster, CFG.edge_spacing)
    for p in peds[:3]:
        assert np.all(inside_convex(cluster.outline, np.c_[STRAIGHT.to_frenet(box_corners(p, 0.5, 0.5))]))
        assert np.all(inside_convex(cluster.footprint, np.c_[STRAIGHT.to_frenet(box_corners(p))]))


@pytest.mark.parametrize(
    "positions",
    [
        [(40.0, 3.0)] * 2,
        [(40.0, 3.0)] * 5,
        [(40.0, 3.0), (40.0, 3.0), (40.5, 3.0)],
    ],
    ids=["two_same", "five_same", "two_same_one_near"],
)
def test_duplicate_pedestrian_positions(positions):
    peds = [ped(f"p{i}", s, d) for i, (s, d) in enumerate(positions)]
    (o,) = run(peds).static
    assert o.kind == ObstacleKind.PEDESTRIAN_CLUSTER and o.members == tuple(p.id for p in peds)
    s_max = max(s for s, _ in positions)
    assert (o.s_min, o.s_max, o.d_min, o.d_max) == pytest.approx((39.25, s_max + 0.75, 2.25, 3.75))


def test_duplicate_positions_below_min_samples_stay_lone():
    peds = [ped("p0", 40.0, 3.0), ped("p1", 40.0, 3.0)]
    scene = run(peds, config=PerceptionConfig(longitudinal_buffer=3.0, dbscan_min_samples=3))
    assert [o.kind for o in scene.static] == [ObstacleKind.PEDESTRIAN] * 2


@pytest.mark.parametrize(
    ("step", "axis"), [(1.0, "s"), (1.2, "d"), (1.0, "diagonal")], ids=["along_s", "along_d", "diagonal"]
)
def test_collinear_pedestrians_form_one_cluster(step, axis):
    offsets = np.arange(6) * step
    sd = {
        "s": np.c_[40.0 + offsets, np.full(6, 2.0)],
        "d": np.c_[np.full(6, 40.0), -2.0 + offsets],
        "diagonal": np.c_[40.0 + offsets, -2.0 + offsets],
    }[axis]
    peds = [ped(f"p{i}", s, d) for i, (s, d) in enumerate(sd)]
    (o,) = run(peds).static
    assert o.kind == ObstacleKind.PEDESTRIAN_CLUSTER and len(o.members) == 6
    for p in peds:
        assert np.all(inside_convex(o.outline, np.c_[STRAIGHT.to_frenet(box_corners(p))]))


def test_pedestrians_without_area_give_a_segment_hull():
    """Zero-size pedestrians, no buffer: every corner on one line; the hull degrades to its two ends."""
    cfg = PerceptionConfig(longitudinal_buffer=3.0, pedestrian_buffer=0.0)
    peds = [ped(f"p{i}", 40.0 + i, 2.0, length=0.0, width=0.0) for i in range(4)]
    (o,) = run(peds, config=cfg).static
    assert o.kind == ObstacleKind.PEDESTRIAN_CLUSTER
    np.testing.assert_allclose(o.outline, [[40.0, 2.0], [43.0, 2.0]], atol=1e-9)
    assert (o.s_min, o.s_max) == pytest.approx((40.0, 43.0))
    (lone,) = run(peds[:1], config=cfg).static
    assert lone.points.shape[1] == 2 and np.allclose(lone.points, [40.0, 2.0])


pedestrian_sets = st.lists(
    st.tuples(
        st.floats(5.0, 40.0),  # s
        st.floats(-2.5, 5.0),  # d
        st.floats(-math.pi, math.pi),  # heading
        st.floats(0.2, 0.8),  # length
        st.floats(0.2, 0.8),  # width
    ),
    min_size=1,
    max_size=25,
)


@settings(max_examples=60, deadline=None)
@given(peds=pedestrian_sets, curved=st.booleans())
def test_every_pedestrian_footprint_lies_inside_its_obstacle(peds, curved):
    ref = CURVED if curved else STRAIGHT
    objects = [
        ped(f"p{i:02d}", s + (30.0 if curved else 0.0), d, heading=h, length=ln, width=w, ref=ref)
        for i, (s, d, h, ln, w) in enumerate(peds)
    ]
    scene = run(objects, ref)
    owner = {m: o for o in scene.obstacles for m in o.members}
    assert sorted(owner) == sorted(p.id for p in objects)  # each pedestrian in exactly one obstacle
    assert sum(len(o.members) for o in scene.obstacles) == len(objects)
    for p in objects:
        o = owner[p.id]
        foot = np.c_[ref.to_frenet(box_corners(p))]
        assert np.all(inside_convex(o.outline, foot, tol=1e-7)), (p.id, o.id)
        assert np.all(inside_convex(o.outline, o.footprint, tol=1e-7))
        if o.kind == ObstacleKind.PEDESTRIAN:
            assert o.id == p.id and o.members == (p.id,)
    # clusters are DBSCAN's on the Frenet centres
    centres = np.c_[ref.to_frenet(np.array([[p.x, p.y] for p in objects]))]
    # at a distance of ε to within rounding, whether two are neighbours depends on how the distance is
    # computed (sklearn's and ours differ in the last bit: (s 5, d 0) and (s 5, d 1.5) on the curve)
    gaps = np.hypot(*(centres[:, None, :] - centres[None, :, :]).transpose(2, 0, 1))
    assume(not np.any(np.abs(gaps - CFG.dbscan_eps) < 1e-9))
    if len(objects) >= CFG.dbscan_min_samples:
        labels = DBSCAN(eps=CFG.dbscan_eps, min_samples=CFG.dbscan_min_samples).fit(centres).labels_
    else:
        labels = np.full(len(objects), -1)
    want = {tuple(sorted(objects[i].id for i in np.flatnonzero(labels == k))) for k in set(labels) - {-1}}
    want |= {(objects[i].id,) for i in np.flatnonzero(labels == -1)}
    assert {o.members for o in scene.obstacles} == want
    for o in scene.obstacles:
        if len(o.members) > 1 or o.kind == ObstacleKind.PEDESTRIAN_CLUSTER:
            assert o.kind == ObstacleKind.PEDESTRIAN_CLUSTER and o.id == "cluster:" + "+".join(o.members)


# -- static / dynamic ------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("speed", "dynamic"), [(0.0, False), (0.49, False), (0.5, True), (7.0, True)], ids=lambda v: str(v)
)
@pytest.mark.parametrize("kind", [ObjectKind.VEHICLE, ObjectKind.PEDESTRIAN])
def test_static_dynamic_split_by_speed(speed, dynamic, kind):
    scene = run([obj("o", 40.0, 1.0, speed=speed, kind=kind)])
    assert len(scene.dynamic) == int(dynamic) and len(scene.static) == int(not dynamic)
    (o,) = scene.obstacles
    assert o.dynamic is dynamic and o.speed == speed
    assert o.kind == (ObstacleKind.VEHICLE if kind == ObjectKind.VEHICLE else ObstacleKind.PEDESTRIAN)
    assert (o.prediction is None) is (not dynamic) and (o.predicted_d is None) is (not dynamic)


def test_moving_pedestrians_are_not_clustered_with_static_ones():
    peds = [ped("still1", 40.0, 4.0), ped("still2", 40.8, 4.0), ped("walker", 40.4, 4.2, speed=1.4, heading=-1.2)]
    scene = run(peds)
    assert [o.id for o in scene.static] == ["cluster:still1+still2"]
    (walker,) = scene.dynamic
    assert walker.id == "walker" and walker.kind == ObstacleKind.PEDESTRIAN and walker.members == ("walker",)
    assert (walker.vs, walker.vd) == pytest.approx((1.4 * math.cos(-1.2), 1.4 * math.sin(-1.2)))


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.0, math.pi])
def test_frenet_velocity_on_a_straight_path(heading):
    (o,) = run([obj("car", 40.0, 1.0, heading=heading, speed=6.0)]).dynamic
    assert (math.cos(o.heading), math.sin(o.heading)) == pytest.approx((math.cos(heading), math.sin(heading)))
    assert (o.vs, o.vd) == pytest.approx((6.0 * math.cos(heading), 6.0 * math.sin(heading)), abs=1e-12)


def test_frenet_velocity_on_the_curve_follows_the_lane():
    """Along a left turn at d > 0 the lane is shorter than the reference: ṡ = v / (1 − κd)."""
    s, d = 50.0, 3.5
    (o,) = run([obj("car", s, d, speed=5.0, ref=CURVED)], CURVED).dynamic
    kappa = float(CURVED.curvature(s))
    assert kappa > 0.03
    assert o.vs == pytest.approx(5.0 / (1.0 - kappa * d), rel=1e-6) and o.vd == pytest.approx(0.0, abs=1e-9)


# -- range, count and order ----------------------------------------------------------------
@pytest.mark.parametrize(
    ("s", "kept"),
    [
        (100.0 - 15.26, False),  # box ends 15.25 behind the ego's s
        (100.0 - 15.24, True),
        (100.0 + 100.0 + 3.0 + 5.24, True),  # box starts at the horizon end + longitudinal buffer
        (100.0 + 100.0 + 3.0 + 5.26, False),
    ],
    ids=["behind_dropped", "behind_kept", "ahead_kept", "ahead_dropped"],
)
def test_range_limits(s, kept):
    ego = EgoState(x=100.0, y=0.0, yaw=0.0, speed=5.0)
    scene = run([obj("car", s, 3.5)], ego=ego)
    assert len(scene.obstacles) == int(kept)


def test_a_car_closing_in_from_behind_is_kept_while_it_would_reach_the_rear_range_in_rear_closing_time():
    # ego at 20 m/s; a car 8 m/s faster is kept out to rear_range + rear_closing_time·8 behind its box,
    # one at the ego's speed (or a parked one) only within rear_range
    ego = EgoState(x=100.0, y=0.0, yaw=0.0, speed=20.0)
    reach = CFG.rear_range + CFG.rear_closing_time * 8.0
    half = 0.5 * 4.5 + CFG.longitudinal_buffer  # the box's half-length along s
    near = run([obj("fast", 100.0 - reach - half + 0.5, 3.5, speed=28.0)], ego=ego)
    far = run([obj("fast", 100.0 - reach - half - 0.5, 3.5, speed=28.0)], ego=ego)
    same = run([obj("same", 100.0 - CFG.rear_range - half - 0.5, 3.5, speed=20.0)], ego=ego)
    assert [o.id for o in near.obstacles] == ["fast"]
    assert far.obstacles == () and same.obstacles == ()


def test_max_obstacles_keeps_the_nearest():
    cars = [obj(f"c{i}", 10.0 + 7.0 * i, 3.5 * (i % 2)) for i in range(10)]
    peds = [ped("pa", 12.0, -2.0), ped("pb", 12.6, -2.0)]  # one cluster, centre 12.3 ahead
    scene = run(cars + peds, config=PerceptionConfig(longitudinal_buffer=3.0, max_obstacles=3))
    assert [o.id for o in scene.obstacles] == ["c0", "cluster:pa+pb", "c1"]
    behind = EgoState(x=60.0, y=0.0, yaw=0.0, speed=5.0)
    scene = run(cars, config=PerceptionConfig(longitudinal_buffer=3.0, max_obstacles=2), ego=behind)
    assert sorted(o.id for o in scene.obstacles) == ["c7", "c8"]  # 3.6 m and 6 m away; c6 is 8 m


def test_max_obstacles_ties_break_by_id():
    car = PerceivedObject(id="b", kind=ObjectKind.VEHICLE, x=30.0, y=2.0, yaw=0.0, speed=0.0, length=4.5, width=1.8)
    cars = [car, PerceivedObject(**{**car.__dict__, "id": "a", "y": -2.0}), obj("c", 50.0, 0.0)]
    scene = run(cars, config=PerceptionConfig(longitudinal_buffer=3.0, max_obstacles=1))
    assert [o.id for o in scene.obstacles] == ["a"]


def test_output_is_sorted_by_s_and_independent_of_input_order():
    objects = [
        obj("car", 30.0, -1.0),
        obj("oncoming", 60.0, 3.5, heading=math.pi, speed=7.0),
        obj("slow", 20.0, 0.0, speed=2.0),
        ped("p1", 45.0, 4.0),
        ped("p2", 45.9, 4.2),
        ped("p3", 46.5, 3.7),
        ped("lone", 70.0, -2.4),
    ]
    first = run(objects)
    assert [o.id for o in first.static] == ["car", "cluster:p1+p2+p3", "lone"]
    assert [o.id for o in first.dynamic] == ["slow", "oncoming"]
    rng = np.random.default_rng(0)
    for _ in range(5):
        again = run([objects[i] for i in rng.permutation(len(objects))])
        for a, b in zip(first.obstacles, again.obstacles, strict=True):
            assert a.id == b.id and a.members == b.members
            np.testing.assert_allclose(a.points, b.points, atol=1e-12)
            np.testing.assert_allclose(a.outline, b.outline, atol=1e-12)


def test_output_arrays_are_read_only():
    scene = run([obj("oncoming", 60.0, 3.5, heading=math.pi, speed=7.0), ped("p1", 40.0, 4.0), ped("p2", 41.0, 4.0)])
    (cluster,), (car,) = scene.static, scene.dynamic
    arrays = (car.points, car.outline, car.footprint, car.prediction, car.predicted_d)
    for arr in (*arrays, cluster.points, cluster.outline, cluster.footprint):
        with pytest.raises(ValueError):
            arr[0] = 0.0


def test_pedestrians_scenario():
    sc = load_scenario(SCENARIOS / "pedestrians.json")
    ref = ReferencePath(sc.reference_path.waypoints)
    objects = [
        obj(o.id, o.frenet.s, o.frenet.d, heading=o.frenet.heading, kind=ObjectKind(o.kind), length=length,
            width=width, ref=ref)
        for o in sc.obstacles
        for length, width in [o.size]
    ]  # fmt: skip
    scene = run(objects, ref)
    members = sorted(m for o in scene.obstacles for m in o.members)
    assert members == sorted(o.id for o in sc.obstacles)
    assert any(o.kind == ObstacleKind.PEDESTRIAN_CLUSTER for o in scene.static)
    parked = by_id(scene)["parked_1"]
    assert (parked.s_min, parked.s_max) == pytest.approx((30.0 - 2.5 - 3.0, 30.0 + 2.5 + 3.0), abs=1e-6)
    assert [o.s for o in scene.static] == sorted(o.s for o in scene.static)


def test_scaled_config_on_the_mushr_track():
    sc = load_scenario(SCENARIOS / "mushr_track.json")
    ref = ReferencePath(sc.reference_path.waypoints)
    cfg = PerceptionConfig().scaled(0.1)
    start = ref.point(0.0)
    ego = EgoState(x=float(start[0]), y=float(start[1]), yaw=float(ref.heading(0.0)), speed=0.8)
    cars = [obj("parked", 3.0, -0.1, length=0.44, width=0.27, ref=ref)]
    cars.append(obj("moving", 9.0, 0.45, heading=math.pi, speed=0.5, length=0.44, width=0.27, ref=ref))
    scene = run(cars, ref, cfg, ego=ego)
    (parked,), (moving,) = scene.static, scene.dynamic
    assert (parked.s_min, parked.s_max) == pytest.approx((3.0 - 0.22 - 0.075, 3.0 + 0.22 + 0.075), abs=1e-6)
    assert (parked.d_min, parked.d_max) == pytest.approx((-0.1 - 0.135 - 0.05, -0.1 + 0.135 + 0.05), abs=1e-6)
    assert_edge_points(parked, cfg.edge_spacing)
    assert moving.id == "moving" and scene.grid.ds == pytest.approx(0.1)
