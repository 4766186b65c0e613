"""Data Processor (DP): perceived objects → obstacles in the Frenet frame (paper Sec. III-A).

Pure: numpy/scipy in, a `FrenetScene` out. One cycle:

1. Every vehicle gets a safety-augmented box (length + 2·longitudinal_buffer, width +
   2·lateral_buffer) turned by its yaw, every pedestrian one with `pedestrian_buffer` on each
   side. The ego, all object centres, all true corners and all buffered-box vertices go to
   the Frenet frame in one vectorised `ReferencePath.to_frenet` call.
2. Static pedestrians are clustered by DBSCAN on their Frenet centres (s, d) (`clustering.dbscan_labels`,
   sklearn's labels without its set-up cost): a cluster becomes
   one obstacle outlined by the convex hull of its members' buffered boxes (`outlines.convex_hull`), a noise
   point a lone pedestrian with its own box. Moving pedestrians are each their own obstacle.
3. Obstacles outside [s0 − rear_range, s0 + N·Δs + longitudinal_buffer] are dropped, then the
   `max_obstacles` nearest to the ego kept.
4. The edge points 𝒪_t are interpolated linearly in Frenet along each outline (`outlines.densify`).
5. Dynamic obstacles get a constant-velocity prediction in Frenet and d̂_k at the knots (`prediction`). A vehicle
   heading along its lane moves sideways at the ḋ measured over recent frames (`lateral_rates`,
   from `LateralRates`), by at most one lane change; one frame's heading is too noisy for that. An
   object that comes with its future (`PerceivedObject.future`, an oracle's: `--prediction recorded`)
   is predicted along it instead (`recorded`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.frenet import ReferencePath
from common.model import (
    Array,
    EgoFrenet,
    EgoState,
    FrenetObstacle,
    FrenetScene,
    Grid,
    ObjectKind,
    ObstacleKind,
    PerceivedObject,
    RoadLimits,
)
from services.perception_proc.clustering import dbscan_labels
from services.perception_proc.config import PerceptionConfig
from services.perception_proc.outlines import convex_hull, densify, stacked_rows
from services.perception_proc.prediction import predict, recorded

# Box corners in units of the half length/width, counter-clockwise from the rear right, so
# outlines are counter-clockwise in (s, d) as well (the Frenet map keeps orientation).
_UNIT_BOX = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
# 1 − κd below this means the point is near or past the centre of curvature, where ṡ is not
# defined; clamping keeps ṡ = v·cos θ / (1 − κd) finite there.
_MIN_ARC_SCALE = 0.1


def process(
    objects: Sequence[PerceivedObject],
    ego: EgoState,
    ref: ReferencePath,
    road: RoadLimits,
    config: PerceptionConfig,
    lateral_rates: Mapping[str, float] | None = None,
) -> FrenetScene:
    """One DP cycle: perceived objects in the map frame → the Frenet scene for DG, BG and PO.

    The ego's (s, d, φ) and the planning grid s_k = s + k·Δs come from the same projection as
    the obstacles. Static and dynamic obstacles each come sorted by (s, id). `lateral_rates`:
    ḋ [m/s] by object id, measured over recent frames (`LateralRates`); a lane-following vehicle
    without one is predicted at constant d.
    """
    obj = _project(objects, ego, ref, config, lateral_rates or {})
    grid = Grid(s0=obj.ego.s, ds=config.ds, n=config.horizon)
    if obj.n == 0:
        return FrenetScene(ego=obj.ego, static=(), dynamic=(), grid=grid, road=road)
    grp = _group(obj, config)
    kept = _select(grp, obj.ego.s, ego, config)

    # Outlines: a single object's buffered box corners, a cluster's hull (and its true hull).
    hull_of = {j: convex_hull(obj.box[stacked_rows(obj.box_off, grp.members(j))]) for j in kept if grp.is_cluster(j)}
    foot_hull_of = {j: convex_hull(obj.foot[stacked_rows(obj.corner_off, grp.members(j))]) for j in hull_of}
    for h in (*hull_of.values(), *foot_hull_of.values()):
        h.flags.writeable = False
    # Edge points of every box (dropped ones too: cheaper than gathering) and hull, in one pass.
    polygon_of = {j: obj.n + r for r, j in enumerate(hull_of)}
    hull_ends = obj.box_off[-1] + np.cumsum([len(h) for h in hull_of.values()], dtype=np.intp)
    points, point_off, _ = densify(
        np.concatenate([obj.box, *hull_of.values()]), np.r_[obj.box_off, hull_ends], config.edge_spacing
    )
    points.flags.writeable = False
    point_off = point_off.tolist()

    dyn = [j for j in kept if grp.dynamic[j]]
    gs = grp.s[dyn]
    behind, ahead = gs - grp.foot_smin[dyn], grp.foot_smax[dyn] - gs
    prediction: Array | list[Array]
    prediction, predicted_d = predict(
        gs, grp.d[dyn], grp.vs[dyn], grp.vd[dyn], behind, ahead, grid.s, config, travel=grp.travel[dyn],
    )
    futures = [None if grp.is_cluster(j) else objects[int(grp.singles[j])].future for j in dyn]
    if any(f is not None for f in futures):
        prediction, predicted_d = recorded(prediction, predicted_d, futures, behind, ahead, grid.s, ref, config)
    row_of = {j: r for r, j in enumerate(dyn)}

    s, d, heading, speed, vs, vd = (a[kept].tolist() for a in (grp.s, grp.d, grp.heading, grp.speed, grp.vs, grp.vd))
    singles, is_ped, foot_boxes = grp.singles.tolist(), obj.is_ped.tolist(), obj.foot.reshape(obj.n, 4, 2)
    static: list[FrenetObstacle] = []
    dynamic: list[FrenetObstacle] = []
    for r, j in enumerate(kept):
        if j in hull_of:
            kind = ObstacleKind.PEDESTRIAN_CLUSTER
            outline, footprint, polygon = hull_of[j], foot_hull_of[j], polygon_of[j]
        else:
            i = singles[j]
            kind = ObstacleKind.PEDESTRIAN if is_ped[i] else ObstacleKind.VEHICLE
            outline, footprint, polygon = obj.corners[i], foot_boxes[i], i
        p = row_of.get(j)
        (static if p is None else dynamic).append(
            FrenetObstacle(
                id=grp.ids[j],
                kind=kind,
                members=grp.member_ids[j],
                s=s[r],
                d=d[r],
                heading=heading[r],
                speed=speed[r],
                vs=vs[r],
                vd=vd[r],
                outline=outline,
                points=points[point_off[polygon] : point_off[polygon + 1]],
                footprint=footprint,
                dynamic=p is not None,
                predicted_d=None if p is None else predicted_d[p],
                prediction=None if p is None else prediction[p],
            )
        )
    return FrenetScene(ego=obj.ego, static=tuple(static), dynamic=tuple(dynamic), grid=grid, road=road)


@dataclass(frozen=True)
class _Projected:
    """The perceived objects in Frenet: n objects, their boxes' vertices stacked."""

    ego: EgoFrenet
    n: int
    ids: list[str]
    is_ped: NDArray[np.bool_]
    x: Array
    y: Array
    speed: Array
    moving: NDArray[np.bool_]
    centre: Array  # (n, 2) [s, d]
    theta: Array  # heading relative to the tangent [rad]
    vs: Array  # ṡ [m/s]
    vd: Array  # ḋ [m/s]
    travel: Array  # bound on the predicted lateral travel |d(t) − d| [m], inf for none
    box: Array  # buffered-box vertices [s, d], object i's rows box_off[i]:box_off[i+1]
    box_off: NDArray[np.intp]
    corners: Array  # (n, 4, 2) buffered-box corners
    foot: Array  # (4n, 2) true corners, object i's rows corner_off[i]:corner_off[i+1]
    corner_off: NDArray[np.intp]


def _project(
    objects: Sequence[PerceivedObject],
    ego: EgoState,
    ref: ReferencePath,
    config: PerceptionConfig,
    lateral_rates: Mapping[str, float],
) -> _Projected:
    """Boxes in the map frame, then the ego, centres and all vertices to Frenet in one call."""
    n = len(objects)
    attrs = np.array([(o.x, o.y, o.yaw, o.speed, o.length, o.width) for o in objects], dtype=float).reshape(n, 6)
    x, y, yaw, speed, length, width = attrs.T
    is_ped = np.array([o.kind == ObjectKind.PEDESTRIAN for o in objects], dtype=bool).reshape(n)
    half = np.column_stack([0.5 * length, 0.5 * width])
    half_buf = half + np.column_stack(
        [
            np.where(is_ped, config.pedestrian_buffer, config.longitudinal_buffer),
            np.where(is_ped, config.pedestrian_buffer, config.lateral_buffer),
        ]
    )
    corner_off = 4 * np.arange(n + 1)
    # Long box edges are split so the Frenet image of a straight edge is followed: on a
    # curve it bows off the chord between the corners (≈ 0.55 m for 10.5 m at a 25 m radius).
    box_body, box_off, corner_idx = densify(
        (half_buf[:, None, :] * _UNIT_BOX).reshape(-1, 2), corner_off, config.vertex_spacing
    )
    cos_y, sin_y = np.cos(yaw), np.sin(yaw)
    xy = np.concatenate(
        [
            [[ego.x, ego.y]],
            np.column_stack([x, y]),
            _to_map((half[:, None, :] * _UNIT_BOX).reshape(-1, 2), np.repeat(np.arange(n), 4), x, y, cos_y, sin_y),
            _to_map(box_body, np.repeat(np.arange(n), np.diff(box_off)), x, y, cos_y, sin_y),
        ]
    )
    fs, fd = ref.to_frenet(xy)
    sd = np.column_stack([fs, fd])
    sd.flags.writeable = False  # outlines and points are views of it
    centre, foot, box = sd[1 : n + 1], sd[n + 1 : 5 * n + 1], sd[5 * n + 1 :]

    phi = ref.frenet_heading(np.concatenate([[ego.yaw], yaw]), fs[: n + 1])
    theta = phi[1:]
    # ṡ = v·cos θ / (1 − κd): off the reference on a curve, a metre of s is (1 − κd) metres of lane.
    arc_scale = np.maximum(1.0 - ref.curvature(centre[:, 0]) * centre[:, 1], _MIN_ARC_SCALE)
    corners = box[corner_idx].reshape(n, 4, 2)
    corners.flags.writeable = False
    keeps_lane = _keeps_lane(theta, is_ped, config)
    measured = np.array([lateral_rates.get(o.id, 0.0) for o in objects], dtype=float).reshape(n)
    measured = np.where(np.abs(measured) >= config.lateral_speed_threshold, measured, 0.0)
    return _Projected(
        ego=EgoFrenet(s=float(fs[0]), d=float(fd[0]), phi=float(phi[0]), speed=float(ego.speed)),
        n=n,
        ids=[o.id for o in objects],
        is_ped=is_ped,
        x=x,
        y=y,
        speed=speed,
        moving=speed >= config.static_speed_threshold,
        centre=centre,
        theta=theta,
        vs=speed * np.cos(theta) / arc_scale,
        vd=np.where(keeps_lane, measured, speed * np.sin(theta)),
        travel=np.where(keeps_lane, config.lane_change_width, np.inf),
        box=box,
        box_off=box_off,
        corners=corners,
        foot=foot,
        corner_off=corner_off,
    )


@dataclass(frozen=True)
class _Groups:
    """Obstacle candidates: the single objects (indices `singles`), then the pedestrian clusters."""

    singles: NDArray[np.intp]
    clusters: list[NDArray[np.intp]]
    ids: list[str]
    member_ids: list[tuple[str, ...]]
    s: Array
    d: Array
    x: Array
    y: Array
    heading: Array
    speed: Array
    vs: Array
    vd: Array
    travel: Array
    box_smin: Array
    box_smax: Array
    foot_smin: Array
    foot_smax: Array
    dynamic: NDArray[np.bool_]

    def is_cluster(self, j: int) -> bool:
        return j >= len(self.singles)

    def members(self, j: int) -> NDArray[np.intp]:
        return self.clusters[j - len(self.singles)] if self.is_cluster(j) else self.singles[j : j + 1]


def _group(obj: _Projected, config: PerceptionConfig) -> _Groups:
    """DBSCAN on the static pedestrians' Frenet centres; everything else stays single."""
    still = obj.is_ped & ~obj.moving
    # Sorted by id so border-point assignment does not depend on the input order.
    peds = np.array(sorted(np.flatnonzero(still), key=obj.ids.__getitem__), dtype=np.intp)
    if len(peds) >= config.dbscan_min_samples:
        labels = dbscan_labels(obj.centre[peds], config.dbscan_eps, config.dbscan_min_samples)
    else:
        labels = np.full(len(peds), -1, dtype=np.intp)
    clusters = [peds[labels == k] for k in range(int(labels.max(initial=-1)) + 1)]
    singles = np.sort(np.concatenate([np.flatnonzero(~still), peds[labels == -1]]))

    members = np.concatenate([singles, *clusters])
    sizes = [1] * len(singles) + [len(m) for m in clusters]
    starts = np.cumsum([0, *sizes[:-1]], dtype=np.intp)
    count = np.array(sizes, dtype=float)

    def mean(v: Array) -> Array:
        return np.add.reduceat(v[members], starts) / count

    def extreme(op: np.ufunc, v: Array) -> Array:
        return op.reduceat(v[members], starts)

    box_s, foot_s = obj.box[:, 0], obj.foot[:, 0].reshape(obj.n, 4)
    v_along, v_across = mean(obj.speed * np.cos(obj.theta)), mean(obj.speed * np.sin(obj.theta))
    n_single = len(singles)
    # A single object keeps its own heading and speed; a cluster moves with its mean velocity.
    speed = np.r_[obj.speed[singles], np.hypot(v_along, v_across)[n_single:]]
    member_ids = [(obj.ids[i],) for i in singles] + [tuple(sorted(obj.ids[i] for i in m)) for m in clusters]
    return _Groups(
        singles=singles,
        clusters=clusters,
        ids=[m[0] for m in member_ids[:n_single]] + ["cluster:" + "+".join(m) for m in member_ids[n_single:]],
        member_ids=member_ids,
        s=mean(obj.centre[:, 0]),
        d=mean(obj.centre[:, 1]),
        x=mean(obj.x),
        y=mean(obj.y),
        heading=np.r_[obj.theta[singles], np.arctan2(v_across, v_along)[n_single:]],
        speed=speed,
        vs=mean(obj.vs),
        vd=mean(obj.vd),
        travel=np.r_[obj.travel[singles], np.full(len(clusters), np.inf)],
        box_smin=extreme(np.minimum, np.minimum.reduceat(box_s, obj.box_off[:-1])),
        box_smax=extreme(np.maximum, np.maximum.reduceat(box_s, obj.box_off[:-1])),
        foot_smin=extreme(np.minimum, foot_s.min(axis=1)),
        foot_smax=extreme(np.maximum, foot_s.max(axis=1)),
        dynamic=speed >= config.static_speed_threshold,
    )


def _select(grp: _Groups, s0: float, ego: EgoState, config: PerceptionConfig) -> list[int]:
    """Indices of the candidates kept, sorted by (s, id).

    Those reaching into [s0 − rear_range, s0 + N·Δs + longitudinal_buffer] (behind, further by
    rear_closing_time·(ṡ − v_ego) for one closing in from behind), then the nearest `max_obstacles`
    of them by map-frame centre distance to the ego (ties by id).
    """
    closing = np.maximum(grp.vs - max(float(ego.speed), 0.0), 0.0)
    rear = config.rear_range + config.rear_closing_time * closing
    in_range = (grp.box_smax >= s0 - rear) & (
        grp.box_smin <= s0 + config.horizon * config.ds + config.longitudinal_buffer
    )
    kept = np.flatnonzero(in_range)
    if len(kept) > config.max_obstacles:
        dist = np.hypot(grp.x[kept] - ego.x, grp.y[kept] - ego.y).tolist()
        kept = kept[sorted(range(len(kept)), key=lambda r: (dist[r], grp.ids[kept[r]]))[: config.max_obstacles]]
    s = grp.s.tolist()
    return sorted(kept.tolist(), key=lambda j: (s[j], grp.ids[j]))


# -- helpers ------------------------------------------------------------------------------
def _keeps_lane(theta: Array, is_ped: NDArray[np.bool_], config: PerceptionConfig) -> NDArray[np.bool_]:
    """Vehicles heading along the lane (either way, within the tolerance): their ḋ is measured over frames.

    A single frame's heading is noisy: 0.02 rad of noise on a car at 7 m/s reads as 0.14 m/s of
    lateral speed, 1.4 m of drift over a 10 s prediction, enough to fake a conflict; 0.05 rad on
    one at 25 m/s reads as 1.25 m/s, a lane change's.
    """
    along = np.minimum(np.abs(theta), np.pi - np.abs(theta))
    return ~is_ped & (along < config.lane_alignment_tolerance)


def _to_map(body: Array, owner: NDArray[np.intp], x: Array, y: Array, c: Array, s: Array) -> Array:
    """Body-frame offsets of the owners' boxes → map-frame points [m]."""
    c, s = c[owner], s[owner]
    return np.column_stack([x[owner] + c * body[:, 0] - s * body[:, 1], y[owner] + s * body[:, 0] + c * body[:, 1]])

